"""A private copy of a calibration directory: the same files, with mocap.toml's zenoh endpoint
on a port of its own (benches and end-to-end tests run beside each other and beside a lab)."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

from groundstation.errors import UsageError


def make_calibration_dir(dst: Path, *, zenoh_port: int, source: Path | None = None) -> Path:
    """Copy ``source``/*.toml and its airframes/ (default ./calibration) to ``dst`` with
    mocap.toml's zenoh ``listen`` endpoint moved to 127.0.0.1:``zenoh_port``; returns ``dst``."""
    src = source if source is not None else Path("calibration")
    mocap = src / "mocap.toml"
    if not mocap.exists():
        raise UsageError(f"{mocap}: missing: the bench needs a mocap calibration to copy")
    dst.mkdir(parents=True, exist_ok=True)
    for f in src.glob("*.toml"):
        shutil.copy(f, dst / f.name)
    if (src / "airframes").is_dir():
        (dst / "airframes").mkdir(exist_ok=True)
        for f in (src / "airframes").glob("*.toml"):
            shutil.copy(f, dst / "airframes" / f.name)
    text = mocap.read_text()
    section = re.search(r"^\[zenoh\]\s*$(.*?)(?=^\[|\Z)", text, flags=re.M | re.S)
    if section is None:
        raise UsageError(f"{mocap}: no [zenoh] table to point at a private port")
    body = section.group(1)
    new_body, n = re.subn(
        r"^listen\s*=.*$", f'listen = ["tcp/127.0.0.1:{zenoh_port}"]', body, flags=re.M
    )
    if n == 0:
        new_body = f'listen = ["tcp/127.0.0.1:{zenoh_port}"]\n' + body
    (dst / "mocap.toml").write_text(text[: section.start(1)] + new_body + text[section.end(1) :])
    return dst
