"""``from fpirhc import store``: the Parquet result store; the code is :mod:`fpirhc.runs.store` (re-exported)."""
from .runs.store import *  # noqa: F401,F403
from .runs.store import __all__  # noqa: F401
