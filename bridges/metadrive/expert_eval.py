#!/usr/bin/env python3
"""An expert (hdsac's native one, or MetaDrive's shipped PPO expert) driving MetaDrive alone:
`expert_eval.py --help`."""

import sys

from hdsac_metadrive.expert_eval import main

if __name__ == "__main__":
    sys.exit(main())
