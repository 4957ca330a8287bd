"""Plant-independent physics machinery: compiled RK4 integrators specialised per plant (``integrators``), the
discrete-time ``Model`` and the plants' symbolic (CasADi) models (``symbolic``).

The plants themselves are defined in ``nmpc_gym.plants``, which builds on this package; nothing here imports
``nmpc_gym.plants`` or ``nmpc_gym.envs`` (a plant definition is read through the ``PlantDefinition`` protocol).
It knows no controller and no env: their kernels are templates in the modules that own them (``agents/``,
``nmpc_gym.envs.step``), compiled per plant by ``integrators.specialise``.
"""

from nmpc_gym.dynamics.model import Model, PlantDefinition, check_integration

__all__ = ["Model", "PlantDefinition", "check_integration"]
