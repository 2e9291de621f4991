"""ifmatch: Implicit Field Supervision for Robust Non-Rigid Shape Matching (Sundararaman, Pai, Ovsjanikov, ECCV 2022).

Data flows one way, one module per step (see README "Map from files to the paper"):
io -> humans / datasets / corrupt -> sampling -> nets -> model -> losses + sdr -> train -> infer -> match
-> metrics + baselines -> evaluate -> plots / render.  `config` and `cli` / `bench` sit beside the flow.
"""

__version__ = "0.1.0"

from . import mode  # noqa: F401  (ifmatch.mode.banner() works after a bare `import ifmatch`)
from .errors import IfmatchError, InputError  # noqa: F401
