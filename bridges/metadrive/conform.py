#!/usr/bin/env python3
"""Paired runs, native simulator against the real MetaDrive: `conform.py --help` (run with the venv
of scripts/setup-metadrive.sh)."""

import sys

from hdsac_metadrive.conform import main

if __name__ == "__main__":
    sys.exit(main())
