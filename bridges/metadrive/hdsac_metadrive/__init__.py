"""The real MetaDrive behind hdsac's zenoh protocol (hdsac/v1): the bridge, its simulated and
real human, and the tools around it (test actor, benchmark, expert evaluation)."""

__version__ = "0.1.0"
