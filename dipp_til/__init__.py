"""dipp-til: PP-TIL personalised motion planning on DIPP with a Theseus planner."""

import warnings

warnings.filterwarnings("ignore", message="Couldn't import skparse", category=UserWarning)
warnings.filterwarnings(
    "ignore",
    message=".*__array__ implementation doesn't accept a copy keyword.*",
    category=DeprecationWarning,
)

__version__ = "0.1.0"
