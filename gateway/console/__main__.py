"""``python -m gateway.console --fd N --mode run|io``: the console process.

Started by the session (``gateway.console_process.start_console``) with one end of the
operator socket passed as file descriptor ``N``; it owns the terminal until the session
ends.
"""

from __future__ import annotations

import argparse
import socket
import sys

from gateway.console.app import console_app
from gateway.operator import ConsoleEndpoint


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gateway.console")
    p.add_argument("--fd", type=int, required=True)
    p.add_argument("--mode", choices=("run", "io"), default="run")
    args = p.parse_args(argv)
    sock = socket.socket(fileno=args.fd)
    endpoint = ConsoleEndpoint(sock)
    try:
        console_app(endpoint, args.mode).run()
    finally:
        endpoint.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
