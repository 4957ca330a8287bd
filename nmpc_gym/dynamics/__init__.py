"""Plant-independent physics machinery: compiled RK4 integrators specialised per plant (``integrators``), the
discrete-time ``Model`` and the plants' symbolic (CasADi) models (``symbolic``).

The plants themselves are defined in ``nmpc_gym.plants``, which builds on this package; nothing here imports
``nmpc_gym.plants`` or ``nmpc_gym.envs`` (a plant definition is read through the ``PlantDefinition`` protocol).
"""

from nmpc_gym.dynamics.model import Model, PlantDefinition, check_integration

__all__ = ["Model", "PlantDefinition", "check_integration"]
