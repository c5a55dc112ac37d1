"""``make demo``: plan the paper's Fig. 2 movement and write it to ./demo_out/."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main(["plan", "--out", "demo_out"]))
