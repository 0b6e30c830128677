"""The mock's control channel: JSON over UDP on 127.0.0.1, for tests and the CLI to inject faults
and read the state; :func:`control_request` is its client."""

from __future__ import annotations

import asyncio
import json
import socket
from collections.abc import Mapping
from dataclasses import asdict
from typing import Any, Protocol

from groundstation.edges.mavlink.px4_modes import MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode_from_name
from groundstation.edges.mavlink.vehicle_messages import Received, SetModeIn
from groundstation.errors import UsageError
from groundstation.mock.faults import MockFaults
from groundstation.mock.px4 import MockPx4


class MockService(Protocol):
    """What the channel needs of the running mock."""

    @property
    def px4(self) -> MockPx4: ...

    def status(self) -> dict[str, Any]: ...

    def now(self) -> float: ...

    def apply_faults(
        self, changes: Mapping[str, Any], duration_s: float | None = None
    ) -> MockFaults: ...


class ControlChannel(asyncio.DatagramProtocol):
    """Requests (one JSON object per datagram), answered to the sender:

    * ``{"cmd": "status"}`` -> ``{"ok": true, "status": {...}}``
    * ``{"cmd": "faults", "set": {"link-loss": true, ...}, "for_s": 2.0}`` -> the faults now
    * ``{"cmd": "battery", "remaining": 0.15}`` (null returns to the model)
    * ``{"cmd": "param", "name": "COM_OF_LOSS_T", "value": 0.5}`` (as from the PX4 shell)
    * ``{"cmd": "rc_mode", "mode": "POSCTL"}``: a pilot flips the RC mode switch. The mock has no
      RC; the switch goes through the commander's mode change (PX4's UserModeIntention::change,
      as for an RC switch), so it is refused or accepted as PX4 would and then held.

    Errors answer ``{"ok": false, "error": "..."}``; the channel never raises into the loop.
    """

    def __init__(self, service: MockService) -> None:
        self._service = service
        self._transport: asyncio.DatagramTransport | None = None
        self.port: int | None = None

    async def open(self, port: int) -> None:
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: self, local_addr=("127.0.0.1", port))
        assert self._transport is not None
        self.port = int(self._transport.get_extra_info("sockname")[1])

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        try:
            request = json.loads(data.decode("utf-8"))
            if not isinstance(request, dict):
                raise UsageError("request must be a JSON object")
            reply = self._answer(request)
        except (UsageError, ValueError, KeyError, TypeError) as exc:
            reply = {"ok": False, "error": str(exc)}
        if self._transport is not None:
            self._transport.sendto(json.dumps(reply, default=str).encode("utf-8"), addr)

    def _answer(self, request: dict[str, Any]) -> dict[str, Any]:
        service = self._service
        cmd = request.get("cmd")
        if cmd == "status":
            return {"ok": True, "status": service.status()}
        if cmd == "faults":
            changes = request.get("set", {})
            if not isinstance(changes, dict):
                raise UsageError("faults: 'set' must be an object")
            duration = request.get("for_s")
            after = service.apply_faults(changes, None if duration is None else float(duration))
            return {"ok": True, "faults": asdict(after)}
        if cmd == "battery":
            remaining = request.get("remaining")
            service.px4.set_battery_remaining(None if remaining is None else float(remaining))
            return {"ok": True}
        if cmd == "param":
            service.px4.set_param(str(request["name"]), request["value"])
            return {"ok": True, "value": service.px4.param(str(request["name"]))}
        if cmd == "rc_mode":
            return self._rc_mode(str(request["mode"]))
        raise UsageError(f"unknown cmd {cmd!r} (allowed: status, faults, battery, param, rc_mode)")

    def _rc_mode(self, name: str) -> dict[str, Any]:
        service = self._service
        mode = mode_from_name(name)
        px4 = service.px4
        msg = SetModeIn(px4.config.system_id, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode.custom_mode)
        t = service.now()
        px4.handle(t, Received(t, ("rc", 0), px4.config.system_id, 0, msg))
        return {"ok": True, "mode": px4.mode.name}


def control_request(
    port: int, request: Mapping[str, Any], *, host: str = "127.0.0.1", timeout_s: float = 2.0
) -> dict[str, Any]:
    """Send one request to a running mock's control channel and return its JSON answer
    (blocking; raises TimeoutError if no answer comes)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(timeout_s)
        sock.sendto(json.dumps(dict(request)).encode("utf-8"), (host, port))
        data, _ = sock.recvfrom(65536)
    reply: dict[str, Any] = json.loads(data.decode("utf-8"))
    return reply
