"""Mocap over mutual TLS: real zenoh 1.x sessions on loopback, certificates made at test time.

A throwaway PKI (openssl CLI) in a temporary calibration directory: the lab's CA, the ground
station's server certificate (SAN 127.0.0.1), the mock publisher's client certificate, and an
intruder's certificate from another CA. The mocap.toml with a ``[zenoh.tls]`` table goes through
the real loader (paths relative to the calibration directory), and both ends are built by the
one ``build_zenoh_config``. The ground station's own publisher must feed poses; a publisher with
another CA's certificate, with no certificate, or on plain TCP must feed none, while the good
publisher, in the same test and on the same key, shows that the path works.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from groundstation.config.mocap_config import (
    MocapConfig,
    TlsIdentity,
    ZenohSettings,
    ZenohTls,
    load_mocap_config,
)
from groundstation.core.mocap_gate import MocapSample
from groundstation.edges.mocap_codec import MocapDecodeError, make_codec
from groundstation.edges.mocap_zenoh import (
    MocapPublisher,
    MocapSubscriber,
    build_zenoh_config,
    open_session,
)
from groundstation.edges.ports import free_port

REPO = Path(__file__).resolve().parents[2]
BODY = "quad1"
RATE_HZ = 100.0
IMPOSTOR_SEQ0 = 1_000_000  # the impostor's sequence numbers, never the good publisher's
IMPOSTOR_S = 2.0  # impostor alone, then both together: each this long
GOOD_MIN = 50  # accepted good poses needed to call the path working (of ~200 sent)

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=30)


def _make_ca(d: Path, name: str) -> None:
    _openssl(
        "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", f"{name}.key", "-out", f"{name}.pem", "-days", "2", "-subj", f"/CN={name}",
        "-addext", "basicConstraints=critical,CA:TRUE",
        "-addext", "keyUsage=critical,keyCertSign,cRLSign",
        cwd=d,
    )  # fmt: skip
    (d / f"{name}.key").chmod(0o600)


def _make_leaf(d: Path, name: str, ca: str, usage: str) -> None:
    """A P-256 certificate for 127.0.0.1/localhost with extended key usage ``usage``."""
    _openssl(
        "req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}",
        cwd=d,
    )  # fmt: skip
    (d / f"{name}.ext").write_text(
        "basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\n"
        f"extendedKeyUsage={usage}\nsubjectAltName=IP:127.0.0.1,DNS:localhost\n"
    )
    _openssl(
        "x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key",
        "-CAcreateserial", "-out", f"{name}.pem", "-days", "2", "-extfile", f"{name}.ext",
        cwd=d,
    )  # fmt: skip
    (d / f"{name}.key").chmod(0o600)


@pytest.fixture(scope="module")
def cal_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A calibration directory with a tls/ PKI: ca, groundstation, mocap (client), intruder."""
    d = tmp_path_factory.mktemp("cal")
    tls = d / "tls"
    tls.mkdir()
    _make_ca(tls, "ca")
    _make_ca(tls, "rogue-ca")
    _make_leaf(tls, "groundstation", "ca", "serverAuth,clientAuth")
    _make_leaf(tls, "mocap", "ca", "clientAuth")
    _make_leaf(tls, "intruder", "rogue-ca", "clientAuth")
    return d


def tls_config(cal_dir: Path, port: int) -> MocapConfig:
    """The shipped mocap.toml, listening on tls/127.0.0.1:``port`` with mutual TLS."""
    text = (REPO / "calibration" / "mocap.toml").read_text(encoding="utf-8")
    old = 'listen = ["tcp/127.0.0.1:7447"]'
    assert old in text
    text = text.replace(old, f'listen = ["tls/127.0.0.1:{port}"]')
    text = text.replace(
        "\n[gate]",
        '\n[zenoh.tls]\nca_file = "tls/ca.pem"\ncert_file = "tls/groundstation.pem"\n'
        'key_file = "tls/groundstation.key"\nmutual = true\n'
        'publisher_cert_file = "tls/mocap.pem"\npublisher_key_file = "tls/mocap.key"\n'
        "\n[gate]",
        1,
    )
    path = cal_dir / f"mocap-{port}.toml"
    path.write_text(text, encoding="utf-8")
    cfg = load_mocap_config(path)
    # Loopback under a loaded CI machine can exceed the lab's 50 ms now and then.
    return dataclasses.replace(cfg, gate=dataclasses.replace(cfg.gate, max_staleness_s=2.0))


class RawCount:
    """Every payload that reaches the ground station's session on the key, gated or not."""

    def __init__(self) -> None:
        self._codec = make_codec("gs1", ros2_frame_id="mocap")
        self._lock = threading.Lock()
        self.seqs: list[int] = []

    def __call__(self, zsample: zenoh.Sample) -> None:
        try:
            d = self._codec.decode(zsample.payload.to_bytes(), check_finite=False)
        except MocapDecodeError:
            return
        with self._lock:
            self.seqs.append(d.seq if d.seq is not None else -1)

    def impostor(self) -> int:
        with self._lock:
            return sum(1 for s in self.seqs if s >= IMPOSTOR_SEQ0)


def play(pubs: list[tuple[MocapPublisher, int]], duration_s: float, i0: int) -> int:
    """Publish a hover pose from each (publisher, first seq) at RATE_HZ; returns the count."""
    n = int(duration_s * RATE_HZ)
    t0 = time.monotonic()
    for i in range(n):
        delay = t0 + i / RATE_HZ - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        for pub, seq0 in pubs:
            pub.publish(BODY, time.time(), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), seq=seq0 + i0 + i)
    return n


def other_ca(tls: ZenohTls, cal_dir: Path) -> ZenohTls:
    """Trusts the lab's CA (it can check the ground station) but shows a rogue CA's certificate."""
    d = cal_dir / "tls"
    return dataclasses.replace(
        tls, identity=TlsIdentity(d / "intruder.pem", d / "intruder.key"), mutual=True
    )


def no_certificate(tls: ZenohTls, cal_dir: Path) -> ZenohTls:
    """Trusts the lab's CA but presents nothing (server-only TLS, as a web browser does)."""
    return dataclasses.replace(tls, mutual=False)


Impostor = Callable[[ZenohSettings, Path], ZenohSettings]


def impostor_settings(kind: str) -> Impostor:
    def make(good: ZenohSettings, cal_dir: Path) -> ZenohSettings:
        assert good.tls is not None
        if kind == "plain tcp":
            tcp = tuple(e.replace("tls/", "tcp/", 1) for e in good.connect)
            return dataclasses.replace(good, connect=tcp, tls=None)
        change = other_ca if kind == "another CA" else no_certificate
        return dataclasses.replace(good, tls=change(good.tls, cal_dir))

    return make


def test_the_toml_block_becomes_zenoh_tls_keys_on_both_ends(cal_dir: Path) -> None:
    cfg = tls_config(cal_dir, 7447)
    tls = cfg.zenoh.tls
    assert tls is not None and tls.mutual
    assert tls.ca_file == (cal_dir / "tls" / "ca.pem").resolve()
    station = json.loads(build_zenoh_config(cfg.zenoh).get_json("transport/link"))
    assert station["protocols"] == ["tls"]
    t = station["tls"]
    assert t["root_ca_certificate"] == str(tls.ca_file)
    assert t["listen_certificate"].endswith("groundstation.pem")
    assert t["listen_private_key"].endswith("groundstation.key")
    assert t["enable_mtls"] is True and t["verify_name_on_connect"] is True
    mock_side = cfg.zenoh.counterpart()
    assert mock_side.connect == ("tls/127.0.0.1:7447",) and mock_side.listen == ()
    m = json.loads(build_zenoh_config(mock_side).get_json("transport/link/tls"))
    assert m["root_ca_certificate"] == str(tls.ca_file)
    assert m["connect_certificate"].endswith("mocap.pem")
    assert m["connect_private_key"].endswith("mocap.key")
    plain = json.loads(
        build_zenoh_config(dataclasses.replace(cfg.zenoh, tls=None)).get_json("transport/link/tls")
    )
    assert plain["root_ca_certificate"] is None and plain["enable_mtls"] in (None, False)


@pytest.mark.parametrize("kind", ["another CA", "no certificate", "plain tcp"])
def test_only_a_publisher_with_a_ca_signed_certificate_feeds_poses(
    cal_dir: Path, kind: str
) -> None:
    port = free_port(socket.SOCK_STREAM)
    cfg = tls_config(cal_dir, port)
    accepted: list[MocapSample] = []
    raw = RawCount()
    session = open_session(cfg.zenoh)
    tap = session.declare_subscriber(cfg.key_for(BODY), raw)
    with MocapSubscriber(cfg, on_sample=accepted.append, session=session) as sub:
        bad_settings = impostor_settings(kind)(cfg.zenoh.counterpart(), cal_dir)
        with MocapPublisher(cfg, settings=bad_settings) as impostor:
            # No session forms, so zenoh never sees the ground station's subscriber.
            assert not impostor.wait_for_subscribers(1.0)
            play([(impostor, IMPOSTOR_SEQ0)], IMPOSTOR_S, 0)
            time.sleep(0.2)
            assert raw.impostor() == 0 and not accepted
            assert sub.latest(BODY) is None
            # (a) the mock's publisher, with the CA-signed client certificate, on the same key,
            # while the impostor keeps publishing.
            with MocapPublisher(cfg, drop_when_congested=False) as good:
                assert good.wait_for_subscribers(5.0), "the CA-signed publisher never matched"
                n_good = play([(good, 0), (impostor, IMPOSTOR_SEQ0)], IMPOSTOR_S, 10_000)
                deadline = time.monotonic() + 3.0
                while len(accepted) < GOOD_MIN and time.monotonic() < deadline:
                    time.sleep(0.02)
    tap.undeclare()
    session.close()
    assert len(accepted) >= GOOD_MIN, f"{len(accepted)} of {n_good} good poses accepted"
    assert all(s.seq is not None and s.seq < IMPOSTOR_SEQ0 for s in accepted)
    assert raw.impostor() == 0, f"{raw.impostor()} impostor poses reached the ground station"
    assert sub.callback_errors == 0
