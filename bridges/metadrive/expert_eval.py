#!/usr/bin/env python3
"""MetaDrive's shipped expert on held-out seeds: `expert_eval.py --help`."""

import sys

from hdsac_metadrive.expert_eval import main

if __name__ == "__main__":
    sys.exit(main())
