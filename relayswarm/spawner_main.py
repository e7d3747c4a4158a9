"""``python -m relayswarm.spawner_main``: the spawner process (:mod:`relayswarm.spawner`).

Its forked agents run the CLI's main; this entry sits above both, so that the spawner (process
management) never imports the CLI that uses it.
"""

import sys

from relayswarm.cli import main as cli_main
from relayswarm.spawner import main

if __name__ == "__main__":
    sys.exit(main(cli_main))
