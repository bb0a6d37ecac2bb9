"""dipp-til: PP-TIL personalised motion planning on DIPP with a Theseus planner.

Importing the package installs no warning filter; see `dipp_til.warning_filters` (entry points only).
"""

__version__ = "0.1.0"
