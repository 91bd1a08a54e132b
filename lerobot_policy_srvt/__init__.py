"""LeRobot plugin entry for S-RVT.

lerobot imports every installed distribution whose name starts with ``lerobot_policy_`` (by that
name); this package is that import, and importing the configuration registers
``--policy.type=srvt``. The policy itself lives in ``srvt_model``.
"""

from srvt_model.configuration_srvt import SRVTConfig
from srvt_model.modeling_srvt import SRVTPolicy
from srvt_model.processor_srvt import make_srvt_pre_post_processors

__all__ = ["SRVTConfig", "SRVTPolicy", "make_srvt_pre_post_processors"]
