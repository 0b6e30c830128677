"""Small programs the namespace test (test_router_netns.py) runs inside its namespaces (which
groundstation/bench/netns.py makes).

``python netns_tools.py relay LISTEN_HOST LISTEN_PORT TARGET_HOST TARGET_PORT``: a plain TCP
relay (a jump host, or ``ssh -L``) until SIGINT/SIGTERM.

``python netns_tools.py viewer HOST:PORT``: a client of the viser dashboard (see ``_viewer``).

Only the standard library, websockets and viser: these start in a fraction of a second.
"""

from __future__ import annotations

import asyncio
import json
import signal
import sys
import time
from typing import Any


async def _relay(listen_host: str, listen_port: int, target_host: str, target_port: int) -> None:
    """Accept on (listen_host, listen_port), copy both ways to (target_host, target_port)."""

    async def pipe(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        try:
            while data := await r.read(65536):
                w.write(data)
                await w.drain()
        except OSError:
            pass
        finally:
            w.close()

    async def handle(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        try:
            tr, tw = await asyncio.open_connection(target_host, target_port)
        except OSError:
            w.close()
            return
        await asyncio.gather(pipe(r, tw), pipe(tr, w))

    server = await asyncio.start_server(handle, listen_host, listen_port)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with server:
        await stop.wait()


def _viewer(address: str) -> None:
    """A dashboard client: GET the page, open viser's WebSocket (the browser's subprotocol) and
    receive until stdin closes; prints ``connected`` once in, then JSON of what it got (message
    arrival times on CLOCK_MONOTONIC, which fly's log uses too)."""
    import threading
    import urllib.request

    import viser
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    with urllib.request.urlopen(f"http://{address}/", timeout=30.0) as page:
        status, body = page.status, page.read()
    got: dict[str, Any] = {"http_status": status, "page_bytes": len(body), "messages": 0,
                           "bytes": 0, "message_t_s": []}  # fmt: skip
    ws = connect(f"ws://{address}/", subprotocols=[f"viser-v{viser.__version__}"],
                 open_timeout=30.0, max_size=None)  # fmt: skip

    def receive() -> None:
        try:
            while True:
                data = ws.recv()
                got["messages"] += 1
                got["bytes"] += len(data)
                got["message_t_s"].append(time.monotonic())
        except ConnectionClosed:
            pass

    t = threading.Thread(target=receive, daemon=True)
    t.start()
    print("connected", time.monotonic(), flush=True)
    sys.stdin.read()
    ws.close()
    t.join(5.0)
    print(json.dumps(got), flush=True)


if __name__ == "__main__" and sys.argv[1:2] == ["relay"]:
    asyncio.run(_relay(sys.argv[2], int(sys.argv[3]), sys.argv[4], int(sys.argv[5])))
elif __name__ == "__main__" and sys.argv[1:2] == ["viewer"]:
    _viewer(sys.argv[2])
