"""calibration/mocap.toml loading: the shipped file, every table's validation, one-line errors."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from groundstation.config.mocap_config import (
    DEFAULT_KEY_TEMPLATE,
    ZenohSettings,
    load_mocap_config,
    parse_mocap_config,
)
from groundstation.core.mocap_frame import MocapFrame
from groundstation.errors import CalibrationError

SHIPPED = Path(__file__).resolve().parents[1] / "calibration" / "mocap.toml"

GOOD = """
[frame]
up_axis = "y"
yaw_offset_deg = 90.0
p_world_mocap_m = [1.0, 2.0, 0.0]
body_yaw_offset_deg = 0.0

[stream]
bodies = ["quad1", "quad2"]
key_template = "lab/{body}/pose"
payload_format = "ros2"

[zenoh]
mode = "client"
connect = ["tcp/192.168.1.10:7447"]

[gate]
max_speed_mps = 8.0
jump_tolerance_m = 0.01
max_staleness_s = 0.04
expected_rate_hz = 100.0
min_rate_hz = 80.0
rate_window_s = 0.5
quat_norm_tol = 0.02

[origin]
lat_deg = 47.0
lon_deg = 8.0
alt_m = 400.0

[source]
method = "test"
date = "2026-01-01"
"""


def edit(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new, 1)


def test_the_shipped_file_loads_with_the_lab_defaults() -> None:
    c = load_mocap_config(SHIPPED)
    assert c.up_axis == "z"
    assert c.key_template == DEFAULT_KEY_TEMPLATE
    assert c.key_for("quad1") == "mocap/quad1/pose"
    assert c.payload_format == "gs1"
    assert c.zenoh == ZenohSettings("peer", (), ("tcp/127.0.0.1:7447",), False)
    assert c.gate.expected_rate_hz == 120.0
    assert c.gate.min_rate_hz <= c.gate.expected_rate_hz
    assert -90.0 <= c.origin.lat_deg <= 90.0
    assert c.source.method
    assert c.frame == MocapFrame.identity()


def test_a_full_file_is_read_field_by_field() -> None:
    c = parse_mocap_config(GOOD)
    assert c.bodies == ("quad1", "quad2")
    assert c.key_for("quad2") == "lab/quad2/pose"
    assert c.payload_format == "ros2"
    assert c.ros2_frame_id == "mocap"  # the documented default
    assert c.zenoh == ZenohSettings("client", ("tcp/192.168.1.10:7447",), (), False)
    g = c.gate
    assert (g.max_speed_mps, g.jump_tolerance_m, g.max_staleness_s) == (8.0, 0.01, 0.04)
    assert (g.expected_rate_hz, g.min_rate_hz, g.rate_window_s, g.quat_norm_tol) == (
        100.0,
        80.0,
        0.5,
        0.02,
    )
    assert (c.origin.lat_deg, c.origin.lon_deg, c.origin.alt_m) == (47.0, 8.0, 400.0)
    # Y-up with a 90 deg yaw offset: mocap +x -> world +y, mocap +y -> up, then the translation.
    p, _ = c.frame.to_world([1.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(p, [1.0, 3.0, 1.0], atol=1e-12)


def test_counterpart_connects_to_the_listen_side_or_shares_the_router() -> None:
    station = ZenohSettings("peer", (), ("tcp/127.0.0.1:7447",), False)
    assert station.counterpart() == ZenohSettings("peer", ("tcp/127.0.0.1:7447",), (), False)
    client = ZenohSettings("client", ("tcp/10.0.0.2:7447",), (), False)
    assert client.counterpart().connect == ("tcp/10.0.0.2:7447",)


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ('up_axis = "y"', 'up_axis = "x"', "frame.up_axis"),
        ("yaw_offset_deg = 90.0", "yaw_offset_deg = 400.0", "frame.yaw_offset_deg"),
        (
            "p_world_mocap_m = [1.0, 2.0, 0.0]",
            "p_world_mocap_m = [1.0, 2.0]",
            "frame.p_world_mocap_m",
        ),
        ('bodies = ["quad1", "quad2"]', "bodies = []", "stream.bodies"),
        ('bodies = ["quad1", "quad2"]', 'bodies = ["quad1", "quad1"]', "stream.bodies"),
        ('bodies = ["quad1", "quad2"]', 'bodies = ["a/b"]', "stream.bodies"),
        ('bodies = ["quad1", "quad2"]', 'bodies = [" quad1"]', "stream.bodies"),
        ('bodies = ["quad1", "quad2"]', "bodies = [1]", "stream.bodies"),
        ('key_template = "lab/{body}/pose"', 'key_template = "lab/pose"', "stream.key_template"),
        ('key_template = "lab/{body}/pose"', 'key_template = "/lab/{body}"', "stream.key_template"),
        ('key_template = "lab/{body}/pose"', 'key_template = "{x}/{body}"', "stream.key_template"),
        ('payload_format = "ros2"', 'payload_format = "json"', "stream.payload_format"),
        ('mode = "client"', 'mode = "server"', "zenoh.mode"),
        ('connect = ["tcp/192.168.1.10:7447"]', "connect = []", "zenoh.connect"),
        ('connect = ["tcp/192.168.1.10:7447"]', 'connect = ["192.168.1.10"]', "zenoh.connect"),
        ("max_speed_mps = 8.0", "max_speed_mps = 0.0", "gate.max_speed_mps"),
        ("jump_tolerance_m = 0.01", "jump_tolerance_m = -0.01", "gate.jump_tolerance_m"),
        ("min_rate_hz = 80.0", "min_rate_hz = 120.0", "gate.min_rate_hz"),
        ("quat_norm_tol = 0.02", "quat_norm_tol = 0.9", "gate.quat_norm_tol"),
        ("lat_deg = 47.0", "lat_deg = 91.0", "origin.lat_deg"),
        ("lon_deg = 8.0", 'lon_deg = "8"', "origin.lon_deg"),
        ("max_staleness_s = 0.04", "max_stalenes_s = 0.04", "gate.max_staleness_s"),
        ("[origin]", "[origins]", "origin"),
        ('method = "test"', 'method = "test"\ncolour = "red"', "source.colour"),
    ],
)
def test_bad_values_give_one_line_naming_file_field_and_value(
    old: str, new: str, field: str
) -> None:
    with pytest.raises(CalibrationError) as info:
        parse_mocap_config(edit(GOOD, old, new), "lab/mocap.toml")
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("lab/mocap.toml: ")
    assert re.search(rf"\b{re.escape(field)}\b", msg), msg


def test_peer_without_any_way_to_meet_anyone_is_refused() -> None:
    text = edit(GOOD, 'mode = "client"\nconnect = ["tcp/192.168.1.10:7447"]', 'mode = "peer"')
    with pytest.raises(CalibrationError, match="reaches nobody"):
        parse_mocap_config(text)
    ok = edit(text, 'mode = "peer"', 'mode = "peer"\nmulticast_scouting = true')
    assert parse_mocap_config(ok).zenoh.multicast_scouting


def test_router_mode_needs_a_listen_endpoint() -> None:
    text = edit(GOOD, 'mode = "client"', 'mode = "router"')
    with pytest.raises(CalibrationError, match=r"zenoh\.listen"):
        parse_mocap_config(text)
    ok = edit(text, 'mode = "router"', 'mode = "router"\nlisten = ["tcp/0.0.0.0:7447"]')
    assert parse_mocap_config(ok).zenoh.listen == ("tcp/0.0.0.0:7447",)


def test_unreadable_file_is_a_calibration_error(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="cannot read"):
        load_mocap_config(tmp_path / "missing.toml")
    bad = tmp_path / "mocap.toml"
    bad.write_text("[frame\n", encoding="utf-8")
    with pytest.raises(CalibrationError, match="not valid TOML"):
        load_mocap_config(bad)


def test_the_room_bounds_the_mocap_origin_and_the_gate() -> None:
    base = SHIPPED.read_text(encoding="utf-8")
    assert parse_mocap_config(base).gate.max_position_m == 1000.0  # the documented default
    far = base.replace("p_world_mocap_m = [0.0, 0.0, 0.0]", "p_world_mocap_m = [1e300, 0.0, 0.0]")
    with pytest.raises(CalibrationError, match=r"frame\.p_world_mocap_m = .*\[-1000, 1000\] m"):
        parse_mocap_config(far)
    small = base.replace("[gate]", "[gate]\nmax_position_m = 12.5")
    assert parse_mocap_config(small).gate.max_position_m == 12.5
    with pytest.raises(CalibrationError, match=r"gate\.max_position_m = 1e\+300"):
        parse_mocap_config(base.replace("[gate]", "[gate]\nmax_position_m = 1e300"))


# -- [zenoh.tls] ------------------------------------------------------------------------------

CERT_PEM = "-----BEGIN CERTIFICATE-----\nMIIB\n-----END CERTIFICATE-----\n"
KEY_PEM = "-----BEGIN PRIVATE KEY-----\nMIGH\n-----END PRIVATE KEY-----\n"
TLS_BLOCK = """
[zenoh.tls]
ca_file = "tls/ca.pem"
cert_file = "tls/gs.pem"
key_file = "tls/gs.key"
"""


def tls_dir(tmp_path: Path) -> Path:
    """A calibration directory with PEM-looking files under tls/ (keys owner-only)."""
    d = tmp_path / "tls"
    d.mkdir()
    for name in ("ca.pem", "gs.pem", "mock.pem"):
        (d / name).write_text(CERT_PEM)
    for name in ("gs.key", "mock.key"):
        (d / name).write_text(KEY_PEM)
        (d / name).chmod(0o600)
    return tmp_path


def _swap_for_a_directory(path: Path) -> None:
    path.unlink()
    path.mkdir()


def tls_text(extra: str = "") -> str:
    text = edit(GOOD, 'connect = ["tcp/192.168.1.10:7447"]', 'connect = ["tls/192.168.1.10:7447"]')
    return edit(text, "\n[gate]", TLS_BLOCK + extra + "\n[gate]")


def test_without_a_tls_table_the_link_is_plain_tcp() -> None:
    assert parse_mocap_config(GOOD).zenoh.tls is None
    assert load_mocap_config(SHIPPED).zenoh.tls is None


def test_tls_paths_are_under_the_calibration_directory_and_mutual_by_default(
    tmp_path: Path,
) -> None:
    cal = tls_dir(tmp_path)
    path = cal / "mocap.toml"
    path.write_text(tls_text(), encoding="utf-8")
    tls = load_mocap_config(path).zenoh.tls
    assert tls is not None
    assert tls.mutual  # the documented default
    assert tls.ca_file == (cal / "tls" / "ca.pem").resolve()
    assert tls.identity.cert_file == (cal / "tls" / "gs.pem").resolve()
    assert tls.identity.key_file == (cal / "tls" / "gs.key").resolve()
    # No publisher certificate named: the mock presents the ground station's own.
    assert tls.counterpart_identity == tls.identity


def test_the_counterpart_presents_the_publisher_certificate(tmp_path: Path) -> None:
    cal = tls_dir(tmp_path)
    extra = (
        'mutual = true\npublisher_cert_file = "tls/mock.pem"\npublisher_key_file = "tls/mock.key"\n'
    )
    z = parse_mocap_config(tls_text(extra), base_dir=cal).zenoh
    assert z.tls is not None
    mock = z.counterpart()
    assert mock.connect == ("tls/192.168.1.10:7447",)
    assert mock.tls is not None
    assert mock.tls.identity.cert_file == (cal / "tls" / "mock.pem").resolve()
    assert mock.tls.counterpart_identity == z.tls.identity
    assert mock.tls.ca_file == z.tls.ca_file and mock.tls.mutual
    assert mock.counterpart().tls == z.tls


@pytest.mark.parametrize(
    ("extra", "field", "why"),
    [
        ('publisher_cert_file = "tls/mock.pem"\n', "zenoh.tls.publisher_key_file", "go together"),
        ("mutual = 1\n", "zenoh.tls.mutual", "true or false"),
        ('cipher = "rc4"\n', "zenoh.tls.cipher", "unknown key"),
    ],
)
def test_tls_table_errors_are_one_line(tmp_path: Path, extra: str, field: str, why: str) -> None:
    cal = tls_dir(tmp_path)
    with pytest.raises(CalibrationError) as info:
        parse_mocap_config(tls_text(extra), "lab/mocap.toml", base_dir=cal)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("lab/mocap.toml: ")
    assert field in msg and why in msg, msg


@pytest.mark.parametrize(
    ("damage", "field", "why"),
    [
        (lambda d: (d / "tls" / "ca.pem").unlink(), "zenoh.tls.ca_file", "No such file"),
        (lambda d: (d / "tls" / "gs.key").chmod(0o640), "zenoh.tls.key_file", "chmod 600"),
        (lambda d: (d / "tls" / "gs.key").chmod(0o604), "zenoh.tls.key_file", "too open"),
        (lambda d: (d / "tls" / "gs.pem").write_text(KEY_PEM), "zenoh.tls.cert_file", "certificate"),
        (lambda d: (d / "tls" / "gs.key").write_text(CERT_PEM), "zenoh.tls.key_file", "private key"),
        (lambda d: _swap_for_a_directory(d / "tls" / "ca.pem"), "zenoh.tls.ca_file",
         "not a regular file"),
    ],
)  # fmt: skip
def test_tls_files_are_checked_at_load(
    tmp_path: Path, damage: Callable[[Path], object], field: str, why: str
) -> None:
    cal = tls_dir(tmp_path)
    parse_mocap_config(tls_text(), base_dir=cal)  # loads before the damage
    damage(cal)
    with pytest.raises(CalibrationError) as info:
        parse_mocap_config(tls_text(), "lab/mocap.toml", base_dir=cal)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("lab/mocap.toml: ")
    assert field in msg and why in msg, msg


def test_tls_and_endpoints_must_agree(tmp_path: Path) -> None:
    cal = tls_dir(tmp_path)
    plain_with_tls = edit(GOOD, "\n[gate]", TLS_BLOCK + "\n[gate]")
    with pytest.raises(CalibrationError, match=r"zenoh\.connect = .*every endpoint must be tls/"):
        parse_mocap_config(plain_with_tls, base_dir=cal)
    tls_without = edit(GOOD, '["tcp/192.168.1.10:7447"]', '["tls/192.168.1.10:7447"]')
    with pytest.raises(CalibrationError, match=r"zenoh\.connect = .*need a \[zenoh\.tls\] table"):
        parse_mocap_config(tls_without)


def test_a_path_with_a_nul_byte_is_one_line(tmp_path: Path) -> None:
    text = edit(tls_text(), 'ca_file = "tls/ca.pem"', 'ca_file = "tls/ca.pem\\u0000"')
    with pytest.raises(CalibrationError, match=r"zenoh\.tls\.ca_file = .*not a usable path"):
        parse_mocap_config(text, base_dir=tls_dir(tmp_path))
