"""Radio channel facade: 3GPP TR 38.901 path loss, LOS, shadowing and the PER error model.

The implementations live in :mod:`.pathloss`, :mod:`.los`, :mod:`.shadowing` and
:mod:`.error_model`; this module is the stable import point named in docs/ARCHITECTURE.md.
"""

from .error_model import ber_from_snr_db, per_from_snr_db
from .los import los_mask, los_mask_exact
from .pathloss import SCENARIOS, SF_CORR_DISTANCE_M, SIGMA_SF_DB, breakpoint_m, d_2d_from_3d, path_loss_db, shadow_sigma_db
from .shadowing import correlated_field

__all__ = [
    "SCENARIOS",
    "SF_CORR_DISTANCE_M",
    "SIGMA_SF_DB",
    "ber_from_snr_db",
    "breakpoint_m",
    "correlated_field",
    "d_2d_from_3d",
    "los_mask",
    "los_mask_exact",
    "path_loss_db",
    "per_from_snr_db",
    "shadow_sigma_db",
]
