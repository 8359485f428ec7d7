#!/usr/bin/env python3
"""A minimal instant actor for tests and benchmarks: `actor.py --help`."""

import sys

from hdsac_metadrive.actor import main

if __name__ == "__main__":
    sys.exit(main())
