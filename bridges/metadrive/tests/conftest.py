"""Fixtures: the hdsac.v1 message classes, built from hdsac's own descriptor set.

Set HDSAC_DESCRIPTOR_SET (a file from `hdsac schemas --descriptor-set FILE`) or HDSAC_BIN (an
hdsac binary to ask); scripts/metadrive-check.sh sets HDSAC_BIN.
"""

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from hdsac_metadrive import protocol as P  # noqa: E402


@pytest.fixture(scope="session")
def fds_bytes():
    try:
        return P.descriptor_set_bytes()
    except P.ProtocolError as e:
        pytest.fail(f"the tests need hdsac's schemas: {e}")


@pytest.fixture(scope="session")
def msgs(fds_bytes):
    return P.load_messages(fds_bytes)


@pytest.fixture(scope="session")
def hdsac_bin():
    exe = os.environ.get("HDSAC_BIN")
    if not exe:
        pytest.fail("set HDSAC_BIN to an hdsac binary (record, ingest, inspect)")
    return exe
