#!/usr/bin/env python3
"""The MetaDrive bridge: `hdsac_metadrive_bridge.py --help` (run with the venv of
scripts/setup-metadrive.sh)."""

import sys

from hdsac_metadrive.cli import main

if __name__ == "__main__":
    sys.exit(main())
