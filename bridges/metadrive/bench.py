#!/usr/bin/env python3
"""Bridge overhead against a raw env.step loop: `bench.py --help`."""

import sys

from hdsac_metadrive.bench import main

if __name__ == "__main__":
    sys.exit(main())
