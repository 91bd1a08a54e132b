"""LeRobot plugin entry for S-RVT.

lerobot imports every installed distribution whose name starts with ``lerobot_policy_`` (by that
name); this package is that import. Registering the ``srvt`` policy type happens when
``srvt_model.configuration_srvt`` is imported, once the policy classes exist there.
"""

import importlib.util

if importlib.util.find_spec("srvt_model.configuration_srvt") is not None:
    import srvt_model.configuration_srvt  # noqa: F401  (registers --policy.type=srvt)
