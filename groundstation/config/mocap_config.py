"""calibration/mocap.toml -> MocapConfig: mocap frame, zenoh stream and session, gate, lab origin.

Tables (all required except where a default is named; unknown keys are errors):

* ``[frame]``   ``up_axis`` ("z" | "y"), ``yaw_offset_deg``, ``p_world_mocap_m`` [x, y, z],
  ``body_yaw_offset_deg`` (see ``core/mocap_frame.py`` for the exact conventions);
* ``[stream]``  ``bodies`` (rigid-body names), ``key_template`` (default ``mocap/{body}/pose``;
  ``{body}`` is replaced by each name; wildcards are allowed for subscribing only),
  ``payload_format`` ("gs1" | "ros2"), ``ros2_frame_id`` (default "mocap", written by publishers);
* ``[zenoh]``   ``mode`` ("peer" | "client" | "router", default "peer"), ``connect`` and
  ``listen`` (endpoint lists such as ``tcp/127.0.0.1:7447``, default empty),
  ``multicast_scouting`` (default false);
* ``[zenoh.tls]`` (optional; plain TCP without it) TLS on ``tls/`` endpoints: ``ca_file`` (the
  CA that signs every certificate of the link), ``cert_file`` and ``key_file`` (the ground
  station's certificate and private key, PEM), ``mutual`` (default true: the listening side asks
  the other for a certificate signed by the CA, so a publisher without one cannot feed poses),
  ``publisher_cert_file`` and ``publisher_key_file`` (what the mock vehicle's publisher presents;
  default: the ground station's own). Paths are relative to the calibration directory; a key
  file readable by group or others is refused, as ssh refuses such a key;
* ``[gate]``    the :class:`MocapGateParams` fields (velocity gate, staleness, rate, quaternion;
  ``max_position_m``, the room's half-size, defaults to 1000 m);
* ``[origin]``  the lab's geodetic origin ``lat_deg``, ``lon_deg``, ``alt_m`` (WGS84, altitude
  above mean sea level), which the PX4 link sends as the EKF's global origin;
* ``[source]``  provenance (``method``, ``date``, ``log``), as in every calibration file.
"""

from __future__ import annotations

import re
import stat
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal, cast

from groundstation.config.calibration_loader import Provenance, read_provenance
from groundstation.config.fields import Table, load_table, parse_table
from groundstation.core import limits as lim
from groundstation.core.mocap_frame import MocapFrame, UpAxis
from groundstation.core.mocap_gate import MocapGateParams
from groundstation.edges.mocap_codec import PAYLOAD_FORMATS, PayloadFormat
from groundstation.errors import CalibrationError

ZenohMode = Literal["peer", "client", "router"]
ZENOH_MODES: tuple[ZenohMode, ...] = ("peer", "client", "router")
DEFAULT_KEY_TEMPLATE = "mocap/{body}/pose"
BODY_PLACEHOLDER = "{body}"

_ENDPOINT = re.compile(r"^[a-z][a-z0-9-]*/\S+$")
_KEY_FORBIDDEN = set("/*$?#{}")
TLS_PREFIX = "tls/"
_KEY_PERMISSIONS_REFUSED = 0o077  # any group or other bit, as ssh wants of a private key
_PEM_CERTIFICATE = b"-----BEGIN CERTIFICATE-----"
_PEM_PRIVATE_KEY = re.compile(rb"-----BEGIN [A-Z ]*PRIVATE KEY-----")


@dataclass(frozen=True)
class TlsIdentity:
    """A certificate and its private key (PEM files), presented to the other end of a link."""

    cert_file: Path
    """The certificate (chain), PEM, signed by the link's CA."""
    key_file: Path
    """Its private key, PEM, readable by its owner only."""


@dataclass(frozen=True)
class ZenohTls:
    """TLS on the mocap link: whom to trust and who this side is (files checked at load)."""

    ca_file: Path
    """The CA certificate, PEM, that both ends' certificates must be signed by."""
    identity: TlsIdentity
    """This side's certificate: presented when listening, and when connecting with ``mutual``."""
    mutual: bool
    """Whether a listener demands a certificate signed by ``ca_file`` from whoever connects."""
    counterpart_identity: TlsIdentity
    """What the other end presents (the mock vehicle's publisher)."""

    def counterpart(self) -> ZenohTls:
        """The same trust seen from the other end: the identities swap places."""
        return replace(self, identity=self.counterpart_identity, counterpart_identity=self.identity)


@dataclass(frozen=True)
class ZenohSettings:
    """How a zenoh session is opened (multicast scouting off unless asked for)."""

    mode: ZenohMode
    """Session mode: peer (default), client (through a router) or router."""
    connect: tuple[str, ...]
    """Endpoints to connect to, e.g. ``tcp/127.0.0.1:7447``."""
    listen: tuple[str, ...]
    """Endpoints to listen on (empty: listen nowhere, unlike zenoh's own default)."""
    multicast_scouting: bool
    """Whether to discover peers by UDP multicast (off: only explicit endpoints)."""
    tls: ZenohTls | None = None
    """TLS on every endpoint (all ``tls/...``), or None for plain TCP."""

    def counterpart(self) -> ZenohSettings:
        """Settings for the other end (e.g. the mock's publisher): a peer that connects to these
        listen endpoints, or to the same endpoints when these only connect (a shared router),
        presenting the counterpart's certificate when TLS is on."""
        return ZenohSettings(
            mode="peer",
            connect=self.listen if self.listen else self.connect,
            listen=(),
            multicast_scouting=self.multicast_scouting,
            tls=self.tls.counterpart() if self.tls is not None else None,
        )


@dataclass(frozen=True)
class GeoOrigin:
    """The lab's geodetic origin (where world ENU's origin is on the globe)."""

    lat_deg: float
    """Latitude, WGS84, deg (north positive)."""
    lon_deg: float
    """Longitude, WGS84, deg (east positive)."""
    alt_m: float
    """Altitude above mean sea level, m."""


@dataclass(frozen=True)
class MocapConfig:
    """Everything the mocap adapters need, validated."""

    up_axis: UpAxis
    """Which mocap axis is up: "z" or "y"."""
    yaw_offset_deg: float
    """Turn of the (Z-up) mocap axes about world up onto ENU, deg (counter-clockwise)."""
    p_world_mocap_m: tuple[float, float, float]
    """Mocap origin in world ENU, m."""
    body_yaw_offset_deg: float
    """Angle from the rigid body's forward axis to the vehicle's nose, deg (counter-clockwise)."""
    bodies: tuple[str, ...]
    """Rigid-body names (one zenoh key each)."""
    key_template: str
    """Key expression with ``{body}`` standing for the rigid-body name."""
    payload_format: PayloadFormat
    """Payload format on the wire: "gs1" or "ros2"."""
    ros2_frame_id: str
    """``header.frame_id`` written by publishers in ros2 format."""
    zenoh: ZenohSettings
    """Session settings of the ground station's side."""
    gate: MocapGateParams
    """Gate and rate-monitor thresholds."""
    origin: GeoOrigin
    """Lab origin for PX4's global origin."""
    source: Provenance
    """Where the values came from."""

    @property
    def frame(self) -> MocapFrame:
        """The mocap -> world transform these values define."""
        return MocapFrame.from_up_axis(
            self.up_axis,
            yaw_offset_deg=self.yaw_offset_deg,
            p_world_mocap_m=self.p_world_mocap_m,
            body_yaw_offset_deg=self.body_yaw_offset_deg,
        )

    def key_for(self, body: str) -> str:
        """The key expression of one rigid body."""
        return self.key_template.replace(BODY_PLACEHOLDER, body)


def load_mocap_config(path: str | Path, *, base_dir: str | Path | None = None) -> MocapConfig:
    """Read and validate calibration/mocap.toml (raises CalibrationError, one line).

    TLS file paths are relative to ``base_dir``, by default the file's own directory.
    """
    base = Path(base_dir) if base_dir is not None else Path(path).parent
    return _read(load_table(path, CalibrationError), base)


def parse_mocap_config(
    text: str, source: str = "<mocap.toml>", *, base_dir: str | Path = "."
) -> MocapConfig:
    """Validate mocap TOML text; ``source`` names it in errors, TLS paths are under ``base_dir``."""
    return _read(parse_table(text, source, CalibrationError), Path(base_dir))


def _read(t: Table, base_dir: Path) -> MocapConfig:
    f = t.table("frame")
    up_axis = cast(UpAxis, f.string("up_axis", choices=("z", "y")))
    yaw_offset_deg = f.number("yaw_offset_deg", min_value=-360.0, max_value=360.0)
    p_world_mocap_m = f.vec3("p_world_mocap_m", bound=lim.POSITION_M)
    body_yaw_offset_deg = f.number("body_yaw_offset_deg", min_value=-360.0, max_value=360.0)
    f.done()

    s = t.table("stream")
    bodies = _bodies(s)
    key_template = _key_template(s)
    payload_format = cast(PayloadFormat, s.string("payload_format", choices=PAYLOAD_FORMATS))
    ros2_frame_id = s.string("ros2_frame_id", "mocap")
    s.done()

    z = t.table("zenoh")
    zenoh = ZenohSettings(
        mode=cast(ZenohMode, z.string("mode", "peer", choices=ZENOH_MODES)),
        connect=_endpoints(z, "connect"),
        listen=_endpoints(z, "listen"),
        multicast_scouting=z.boolean("multicast_scouting", False),
        tls=_tls(z, base_dir),
    )
    if zenoh.mode == "client" and not zenoh.connect:
        raise z.error("connect", [], "client mode needs at least one router endpoint")
    if zenoh.mode == "router" and not zenoh.listen:
        raise z.error("listen", [], "router mode needs at least one listen endpoint")
    if zenoh.mode == "peer" and not (zenoh.connect or zenoh.listen or zenoh.multicast_scouting):
        raise z.error("listen", [], "a peer with no endpoints and no scouting reaches nobody")
    _check_endpoint_protocols(z, zenoh)
    z.done()

    g = t.table("gate")
    expected_rate_hz = g.number("expected_rate_hz", positive=True, bound=lim.MOCAP_RATE_HZ)
    gate = MocapGateParams(
        max_speed_mps=g.number("max_speed_mps", positive=True, bound=lim.GATE_SPEED_MPS),
        jump_tolerance_m=g.number("jump_tolerance_m", nonnegative=True, bound=lim.GATE_JUMP_M),
        max_staleness_s=g.number("max_staleness_s", positive=True, bound=lim.GATE_STALENESS_S),
        expected_rate_hz=expected_rate_hz,
        min_rate_hz=g.number(
            "min_rate_hz", positive=True, max_value=expected_rate_hz, bound=lim.MOCAP_RATE_HZ
        ),
        rate_window_s=g.number("rate_window_s", positive=True, bound=lim.GATE_WINDOW_S),
        quat_norm_tol=g.number("quat_norm_tol", positive=True, max_value=0.5),
        max_position_m=g.number("max_position_m", lim.ROOM_EXTENT_M, bound=lim.GATE_POSITION_M),
    )
    g.done()

    o = t.table("origin")
    origin = GeoOrigin(
        lat_deg=o.number("lat_deg", min_value=-90.0, max_value=90.0),
        lon_deg=o.number("lon_deg", min_value=-180.0, max_value=180.0),
        alt_m=o.number("alt_m", min_value=-500.0, max_value=9000.0),
    )
    o.done()

    source = read_provenance(t)
    t.done()
    return MocapConfig(
        up_axis=up_axis,
        yaw_offset_deg=yaw_offset_deg,
        p_world_mocap_m=p_world_mocap_m,
        body_yaw_offset_deg=body_yaw_offset_deg,
        bodies=bodies,
        key_template=key_template,
        payload_format=payload_format,
        ros2_frame_id=ros2_frame_id,
        zenoh=zenoh,
        gate=gate,
        origin=origin,
        source=source,
    )


def _string_list(t: Table, key: str, default: list[str] | None = None) -> list[str]:
    if default is None and not t.has(key):
        raise CalibrationError(f"{t.source}: {t.field_name(key)} is missing: required")
    # fields.Table has no list-of-strings accessor; its getter marks the key used for done().
    v = t._get(key, default)
    if not isinstance(v, list) or not all(isinstance(e, str) for e in v):
        raise t.error(key, v, "must be a list of strings")
    return list(v)


def _bodies(s: Table) -> tuple[str, ...]:
    names = _string_list(s, "bodies")
    if not names:
        raise s.error("bodies", names, "name at least one rigid body")
    for n in names:
        if not n or n != n.strip() or _KEY_FORBIDDEN & set(n):
            raise s.error(
                "bodies",
                names,
                f"{n!r}: names must be non-empty, without surrounding spaces or / * $ ? # {{ }}",
            )
    if len(set(names)) != len(names):
        raise s.error("bodies", names, "names must be unique")
    return tuple(names)


def _key_template(s: Table) -> str:
    k = s.string("key_template", DEFAULT_KEY_TEMPLATE)
    if k.count(BODY_PLACEHOLDER) != 1:
        raise s.error("key_template", k, "must contain {body} exactly once")
    rest = k.replace(BODY_PLACEHOLDER, "b")
    if "{" in rest or "}" in rest:
        raise s.error("key_template", k, "only the {body} placeholder is allowed")
    if rest.startswith("/") or rest.endswith("/") or "//" in rest or any(c.isspace() for c in rest):
        raise s.error("key_template", k, "no leading, trailing or doubled '/' and no spaces")
    return k


def is_endpoint(text: str) -> bool:
    """Whether ``text`` looks like a zenoh endpoint, ``<protocol>/<address>`` (tcp/host:port)."""
    return _ENDPOINT.match(text) is not None


def _endpoints(z: Table, key: str) -> tuple[str, ...]:
    eps = _string_list(z, key, [])
    for e in eps:
        if not is_endpoint(e):
            raise z.error(key, eps, f"{e!r}: endpoints look like tcp/127.0.0.1:7447")
    return tuple(eps)


def _check_endpoint_protocols(z: Table, zenoh: ZenohSettings) -> None:
    """With TLS every endpoint is ``tls/`` (one plain one would let any publisher in), and a
    ``tls/`` endpoint needs the [zenoh.tls] table (zenoh would otherwise trust the web's CAs)."""
    for key, eps in (("connect", zenoh.connect), ("listen", zenoh.listen)):
        for e in eps:
            if zenoh.tls is not None and not e.startswith(TLS_PREFIX):
                raise z.error(
                    key, list(eps), f"{e!r}: with [zenoh.tls] every endpoint must be tls/..."
                )
            if zenoh.tls is None and e.startswith(TLS_PREFIX):
                raise z.error(key, list(eps), f"{e!r}: tls/ endpoints need a [zenoh.tls] table")


def _tls(z: Table, base_dir: Path) -> ZenohTls | None:
    tt = z.optional_table("tls")
    if tt is None:
        return None
    ca_file = _pem_file(tt, "ca_file", base_dir, _PEM_CERTIFICATE, "a PEM certificate")
    identity = _identity(tt, "cert_file", "key_file", base_dir)
    mutual = tt.boolean("mutual", True)
    has_cert, has_key = tt.has("publisher_cert_file"), tt.has("publisher_key_file")
    if has_cert != has_key:
        missing = "publisher_key_file" if has_cert else "publisher_cert_file"
        raise tt.fail(
            f"{tt.field_name(missing)} is missing: publisher_cert_file and "
            "publisher_key_file go together"
        )
    counterpart = (
        _identity(tt, "publisher_cert_file", "publisher_key_file", base_dir)
        if has_cert
        else identity
    )
    tt.done()
    return ZenohTls(
        ca_file=ca_file, identity=identity, mutual=mutual, counterpart_identity=counterpart
    )


def _identity(t: Table, cert_key: str, key_key: str, base_dir: Path) -> TlsIdentity:
    cert = _pem_file(t, cert_key, base_dir, _PEM_CERTIFICATE, "a PEM certificate")
    key = _pem_file(t, key_key, base_dir, _PEM_PRIVATE_KEY, "a PEM private key", private=True)
    return TlsIdentity(cert_file=cert, key_file=key)


def _pem_file(
    t: Table,
    key: str,
    base_dir: Path,
    marker: bytes | re.Pattern[bytes],
    what: str,
    *,
    private: bool = False,
) -> Path:
    """The absolute path of an existing, readable PEM file (a private key: owner-only)."""
    name = t.string(key)
    if not name:
        raise t.error(key, name, f"must name {what} file")
    p = base_dir / name
    try:
        p = p.resolve()
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):
            raise t.error(key, name, f"{p} is not a regular file")
        mode = stat.S_IMODE(st.st_mode)
        if private and mode & _KEY_PERMISSIONS_REFUSED:
            raise t.error(
                key,
                name,
                f"{p}: permissions {mode:04o} are too open for a private key (group or others "
                f"may read it): chmod 600 {p}",
            )
        data = p.read_bytes()
    except OSError as exc:
        raise t.error(key, name, f"{p}: cannot read ({exc.strerror or exc})") from None
    except ValueError as exc:  # a NUL byte in the path
        raise t.error(key, name, f"not a usable path ({exc})") from None
    found = marker.search(data) if isinstance(marker, re.Pattern) else marker in data
    if not found:
        raise t.error(key, name, f"{p} is not {what}")
    return p
