"""A zenoh router for the stand-in eclipse/zenoh image: `zenohd -c CONFIG` in zenoh-python.

The real image's zenohd takes many options; docker-compose.yml passes only `-c`, so that is all
this accepts. It runs until SIGTERM or SIGINT (docker stop), then closes the session.
"""

import argparse
import signal
import threading
from importlib.metadata import version

import zenoh


def main() -> None:
    parser = argparse.ArgumentParser(prog="zenohd")
    parser.add_argument("-c", "--config", help="a zenoh json5 configuration file")
    args = parser.parse_args()
    config = zenoh.Config.from_file(args.config) if args.config else zenoh.Config()
    config.insert_json5("mode", '"router"')
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    with zenoh.open(config) as session:
        print(f"zenohd (eclipse-zenoh {version('eclipse-zenoh')}): {session.zid()}", flush=True)
        stop.wait()


if __name__ == "__main__":
    main()
