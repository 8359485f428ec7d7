#!/usr/bin/env python3
"""What a contact does on the real MetaDrive: `contacts.py --help`."""

import sys

from hdsac_metadrive.contacts import main

if __name__ == "__main__":
    sys.exit(main())
