"""The plants as CasADi expressions: f(x, u, p) -> dx/dt with the params as a symbolic vector, and its
RK4 discretisation, for building your own optimal controllers (CasADi, do-mpc, acados) on these plants.

    from nmpc_gym.plants import ARM
    model = symbolic_model(ARM)               # needs the nlmpc extra: pip install "nmpc_gym[nlmpc]"
    F = model.discretise(dt=0.01, substeps=2)  # casadi.Function (x, u, p) -> x_next
    F(x0, u0, ARM.params_type().to_array())

Each plant writes ``symbolic(x, u, p)`` from the same equations as its compiled ``deriv`` (tests compare
the two, and Pinocchio for the arm, to 1e-10). A mismatched model is another numeric ``p``, not a rebuild.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from nmpc_gym.dynamics.model import PlantDefinition


def casadi() -> Any:
    """The casadi module, or an ImportError that says how to install it."""
    try:
        import casadi as ca
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError(
            'symbolic models and the full-NMPC agents need CasADi: pip install "nmpc_gym[nlmpc]"'
        ) from exc
    return ca


class SymbolicModel:
    """A plant's dynamics as CasADi functions (SX), parameters symbolic.

    Attributes:
        plant: the plant definition.
        f: ``casadi.Function`` (x, u, p) -> dx/dt.
        nx, nu, n_params: sizes; ``p`` is ``params.to_array()`` (``plant.params_type.field_names()`` order).
    """

    def __init__(self, plant: PlantDefinition) -> None:
        ca = casadi()
        if plant.symbolic is None:
            raise ValueError(f"plant {plant.name!r} has no symbolic model (Plant.symbolic); the CasADi agents need one")
        self.plant = plant
        self.nx, self.nu, self.n_params = plant.nx, plant.nu, len(plant.params_type.field_names())
        x, u, p = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu), ca.SX.sym("p", self.n_params)
        xdot = ca.vertcat(*plant.symbolic(x, u, p))
        if xdot.shape != (self.nx, 1):
            raise ValueError(
                f"plant {plant.name!r}: symbolic(x, u, p) must give {self.nx} expressions, got shape {xdot.shape}"
            )
        self.f = ca.Function("f", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])

    def discretise(self, dt: float, substeps: int) -> Any:
        """``casadi.Function`` (x, u, p) -> x after one period dt: ``substeps`` RK4 steps, u held (the same
        discretisation as the compiled ``Model``)."""
        ca = casadi()
        x, u, p = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu), ca.SX.sym("p", self.n_params)
        h = dt / substeps
        z = x
        for _ in range(substeps):
            k1 = self.f(z, u, p)
            k2 = self.f(z + 0.5 * h * k1, u, p)
            k3 = self.f(z + 0.5 * h * k2, u, p)
            k4 = self.f(z + h * k3, u, p)
            z = z + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return ca.Function("F", [x, u, p], [z], ["x", "u", "p"], ["x_next"])


def symbolic_model(plant: PlantDefinition) -> SymbolicModel:
    """The CasADi model of a plant (needs the ``nlmpc`` extra)."""
    return SymbolicModel(plant)
