"""Full nonlinear MPC (CasADi) as the yardstick: multiple shooting, solved by IPOPT ("nlmpc") or by one
Gauss-Newton SQP real-time iteration per sample ("rti").

The optimal control problem over N samples, from the measured state x(t):

    min  sum_{k=1..N} c_k   s.t.  x_0 = x(t),  x_{k+1} = F(x_k, u_k + d; p),  |u_k| <= u_max

with F the plant's RK4 discretisation (``nmpc_gym.dynamics.symbolic``; the same as the compiled model),
p the model params (a parameter of the problem: a mismatched model is another number, not a rebuild)
and d the input-disturbance estimate of nMPC (``disturbance_gain``; 0 switches it off). Two costs:

* ``cost="tracking"`` (default): c_k = sum Q (y_k - r(t + k dt))^2 + sum W_du (u_{k-1} - u_{k-2})^2, the
  task's output weights and a move-rate penalty (u_{-1} = the last applied input): track as tightly as
  the plant and the limits allow.
* ``cost="task"``: c_k = sum Q (y_k - r(t + k dt))^2 + sum R u_{k-1}^2, exactly the env's stage cost.

The last stage's output term is multiplied by ``terminal_weight``. Both costs are sums of squares, so
"rti" uses the Gauss-Newton Hessian J'J of the residuals; its QP (in the multiple-shooting variables,
stage-interleaved) is solved by a CasADi conic solver (``qp_solver``). Both warm-start from the previous
solution shifted by one sample (primal and, for IPOPT, dual).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.base import AgentBase, NumericalTrouble
from agents.costs import COSTS, DU_WEIGHT_FACTOR, check_du_weight, require_preview
from agents.correction import ModelCorrection
from agents.disturbance import disturbance_gain
from agents.observer import EstimatorTuning
from nmpc_gym import validation
from nmpc_gym.dynamics import Model
from nmpc_gym.dynamics.symbolic import casadi, symbolic_model
from nmpc_gym.task import TrackingTask

QP_SOLVERS = ("piqp", "qrqp", "proxqp", "qpoases", "osqp")  # the default first (scripts/benchmark.py --only qp)


IPOPT_OK = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass(frozen=True)
class OCPTuning:
    """The optimal control problem shared by "nlmpc" and "rti".

    Attributes:
        horizon: prediction horizon N [samples]; the env's preview must cover it.
        cost: "tracking" (output error + move rate) or "task" (exactly the env's stage cost).
        du_weight: move-rate weight per input of the tracking cost (a number or one per input; None:
            ``DU_WEIGHT_FACTOR`` x the task's input weights, i.e. 1e-6 per (N m)^2 on the pendulum and arm).
        terminal_weight: factor on the last stage's output error weight.
        substeps: RK4 sub-steps of the prediction model (None: the task's).
        disturbance_gain: integration gain of nMPC's input-disturbance estimate in [0, 1] (0: off).
    """

    horizon: int = 30
    cost: str = "tracking"
    du_weight: float | tuple[float, ...] | None = None
    terminal_weight: float = 1.0
    substeps: int | None = None
    disturbance_gain: float = 0.5

    def __post_init__(self) -> None:
        validation.integer("horizon", self.horizon, minimum=1)
        validation.choice("cost", self.cost, COSTS)
        validation.real("terminal_weight", self.terminal_weight, nonneg=True)
        check_du_weight(self.du_weight, self.cost)
        if self.substeps is not None:
            validation.integer("substeps", self.substeps, minimum=1)
        disturbance_gain(self.disturbance_gain)


@dataclass(frozen=True)
class NLMPCConfig:
    """Options of "nlmpc": the OCP solved by IPOPT to convergence every sample.

    Attributes:
        ocp: horizon, cost, du_weight, terminal_weight, substeps, disturbance_gain (``OCPTuning``).
        max_iter: IPOPT iteration limit per sample; tol: IPOPT's convergence tolerance.
        observer: estimator, delay_compensation, position_noise, process_noise (``EstimatorTuning``).
    """

    ocp: OCPTuning = OCPTuning()
    max_iter: int = 200
    tol: float = 1e-8
    observer: EstimatorTuning = EstimatorTuning()

    @property
    def substeps(self) -> int | None:
        return self.ocp.substeps

    def __post_init__(self) -> None:
        validation.parts(self)
        validation.integer("max_iter", self.max_iter, minimum=1)
        validation.real("tol", self.tol, positive=True)


@dataclass(frozen=True)
class RTIConfig:
    """Options of "rti": one Gauss-Newton SQP iteration (one QP) per sample.

    Attributes:
        ocp: as for "nlmpc".
        qp_solver: the CasADi conic solver of the QP (``QP_SOLVERS``), default "piqp" (sparse interior
            point), the fastest of them in ``scripts/benchmark.py --only qp``, which measures each solver's
            act() time and failures on the arm's QPs.
        observer: as for "nlmpc" (``EstimatorTuning``).
    """

    ocp: OCPTuning = OCPTuning()
    qp_solver: str = "piqp"
    observer: EstimatorTuning = EstimatorTuning()

    @property
    def substeps(self) -> int | None:
        return self.ocp.substeps

    def __post_init__(self) -> None:
        validation.parts(self)
        validation.choice("qp_solver", self.qp_solver, QP_SOLVERS)


class ShootingOCP:
    """The multiple-shooting problem in CasADi symbols: variables w = (x_0, u_0, x_1, u_1, ..., x_N),
    parameters P = (x(t), r(t+1..t+N), u_prev, d, p), residuals (cost = |res|^2), equality constraints g."""

    def __init__(self, task: TrackingTask, tuning: OCPTuning, substeps: int) -> None:
        ca = casadi()
        sym = symbolic_model(task.plant)
        F = sym.discretise(task.dt, substeps)
        N, nx, nu, ny = tuning.horizon, task.nx, task.nu, task.ny
        self.N, self.nx, self.nu = N, nx, nu
        X = [ca.SX.sym(f"x{k}", nx) for k in range(N + 1)]
        U = [ca.SX.sym(f"u{k}", nu) for k in range(N)]
        w = []
        for k in range(N):
            w += [X[k], U[k]]
        self.w = ca.vertcat(*w, X[N])
        x_meas, r = ca.SX.sym("x_meas", nx), ca.SX.sym("r", N * ny)
        u_prev, d, p = ca.SX.sym("u_prev", nu), ca.SX.sym("d", nu), ca.SX.sym("p", sym.n_params)
        self.P = ca.vertcat(x_meas, r, u_prev, d, p)
        self.g = ca.vertcat(X[0] - x_meas, *[X[k + 1] - F(X[k], U[k] + d, p) for k in range(N)])
        q = np.sqrt(task.output_weights)
        if tuning.cost == "tracking":
            du = DU_WEIGHT_FACTOR * task.input_weights if tuning.du_weight is None else tuning.du_weight
            move_w = np.sqrt(validation.vector("du_weight", du, nu, nonneg=True))
        res = []
        for k in range(1, N + 1):
            y = ca.vertcat(*[X[k][i] for i in task.output_index])
            tw = np.sqrt(tuning.terminal_weight) if k == N else 1.0
            res.append(tw * q * (y - r[(k - 1) * ny : k * ny]))
            if tuning.cost == "tracking":
                res.append(move_w * (U[k - 1] - (U[k - 2] if k > 1 else u_prev)))
            else:
                res.append(np.sqrt(task.input_weights) * U[k - 1])
        self.res = ca.vertcat(*res)
        stage = nx + nu
        self.u0 = slice(nx, nx + nu)  # u_0 in w
        self.n_w = int(self.w.shape[0])
        self.lbw = np.full(self.n_w, -np.inf)
        self.ubw = np.full(self.n_w, np.inf)
        for k in range(N):
            self.lbw[k * stage + nx : (k + 1) * stage] = -task.u_max
            self.ubw[k * stage + nx : (k + 1) * stage] = task.u_max
        self.stage = stage

    def shift(self, v: np.ndarray) -> np.ndarray:
        """A stage-interleaved vector (x_0, u_0, ..., x_N) shifted by one sample: stage k <- stage k + 1,
        the new last stage (x_N, u_{N-1}) and x_N repeated (the warm start)."""
        s, nx = self.stage, self.nx
        out = np.empty_like(v)
        out[: -s - nx] = v[s:-nx]
        out[-s - nx : -s] = v[-nx:]
        out[-s:-nx] = v[-s:-nx]
        out[-nx:] = v[-nx:]
        return out

    def shift_multipliers(self, lam_g: np.ndarray) -> np.ndarray:
        """The constraint multipliers (nx per constraint block, the initial-value block first) shifted by one
        sample: the new initial block takes the old first dynamics block (the same costate)."""
        nx = self.nx
        return np.concatenate([lam_g[nx:], lam_g[-nx:]])

    def initial_guess(self, model: Model, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """The model's trajectory from x with u held (the plant input u + d, as in the constraints)."""
        w = np.empty(self.n_w)
        z = x.copy()
        for k in range(self.N):
            w[k * self.stage : k * self.stage + self.nx] = z
            w[k * self.stage + self.nx : (k + 1) * self.stage] = u
            z = model.step(z, u + d)
        w[-self.nx :] = z
        return w


class FullNMPC(AgentBase):
    """Multiple-shooting NMPC on the plant's symbolic model (see the module docstring)."""

    def __init__(
        self,
        model: Model,
        task: TrackingTask,
        tuning: OCPTuning,
        *,
        name: str,
        qp_solver: str = "piqp",
        max_iter: int = 200,
        tol: float = 1e-8,
    ) -> None:
        if task.plant.symbolic is None:
            raise ValueError(
                f"{name} needs the plant's symbolic model; plant {task.plant.name!r} has no Plant.symbolic"
            )
        super().__init__(task)
        require_preview(task, tuning.horizon, name)
        self.name = name
        self.model = model
        self.tuning = tuning
        self.qp_solver, self.max_iter, self.tol = qp_solver, max_iter, tol
        self.correction = ModelCorrection(model, task, tuning.disturbance_gain, output_bias=False)
        self._build()
        self._reset()

    def _build(self) -> None:
        """Build the solver once (CasADi objects are rebuilt after unpickling, not pickled)."""
        ca = casadi()
        ocp = self.ocp = ShootingOCP(self.task, self.tuning, self.model.substeps)
        if self.name == "nlmpc":
            opts = {
                "ipopt.print_level": 0,
                "print_time": False,
                "ipopt.sb": "yes",
                "ipopt.tol": self.tol,
                "show_eval_warnings": False,
                "ipopt.max_iter": self.max_iter,
                "ipopt.warm_start_init_point": "yes",
                "ipopt.warm_start_bound_push": 1e-9,
                "ipopt.warm_start_mult_bound_push": 1e-9,
                "ipopt.mu_init": 1e-4,
            }
            self.solver = ca.nlpsol(
                "nlmpc", "ipopt", {"x": ocp.w, "p": ocp.P, "f": ca.sumsqr(ocp.res), "g": ocp.g}, opts
            )
        else:
            J = ca.jacobian(ocp.res, ocp.w)
            H, h = ca.mtimes(J.T, J), ca.mtimes(J.T, ocp.res)
            A = ca.jacobian(ocp.g, ocp.w)
            data = ca.Function("qp_data", [ocp.w, ocp.P], [H, h, A, ocp.g])
            qp_opts = {"error_on_fail": False}  # failures are read from the step's residual (an exception in the
            # embedded call would make CasADi print every QP input)
            if self.qp_solver == "qrqp":
                qp_opts.update({"print_iter": False, "print_header": False, "print_info": False})
            elif self.qp_solver == "osqp":
                qp_opts.update({"osqp": {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9, "polish": True}})
            elif self.qp_solver == "qpoases":
                qp_opts.update({"printLevel": "none"})
            elif self.qp_solver == "piqp":
                qp_opts.update({"piqp": {"verbose": False}})
            elif self.qp_solver == "proxqp":  # its defaults (eps 1e-3, no iteration limit) stall on the arm
                qp_opts.update({"proxqp": {"eps_abs": 1e-9, "max_iter": 1000, "verbose": False}})
            qp = ca.conic("rti_qp", self.qp_solver, {"h": H.sparsity(), "a": A.sparsity()}, qp_opts)
            wbar, P = ca.MX.sym("w", ocp.n_w), ca.MX.sym("P", ocp.P.shape[0])
            Hm, hm, Am, gm = data(wbar, P)
            # bounds must be finite and ordered or the conic raises (and CasADi prints the whole QP): a NaN or
            # infinite constraint value (a diverging warm start) becomes 0, and the residual below still sees it
            gs = ca.if_else(gm == gm, ca.fmin(ca.fmax(gm, -1e20), 1e20), 0)
            sol = qp(h=Hm, g=hm, a=Am, lba=-gs, uba=-gs, lbx=ocp.lbw - wbar, ubx=ocp.ubw - wbar)
            # the linearised dynamics' residual of the step tells a solved QP from a failed one
            residual = ca.norm_inf(ca.mtimes(Am, sol["x"]) + gm)
            self._rti = ca.Function("rti", [wbar, P], [wbar + sol["x"], residual])
            self.solver = self._rti_step

    def _rti_step(self, w0: np.ndarray, P: np.ndarray) -> np.ndarray:
        """One Gauss-Newton SQP iteration from w0 (one QP) and the new point."""
        w, residual = self._rti(w0, P)
        if not float(residual) <= 1e-6:  # also for NaN: non-finite data (a diverging linearisation)
            raise NumericalTrouble(f"rti: the QP failed (dynamics residual {float(residual):.3g})")
        return np.array(w).ravel()

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for key in ("solver", "ocp", "_rti"):
            state.pop(key, None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._build()

    def _reset(self) -> None:
        self.w: np.ndarray | None = None
        self.lam_g: np.ndarray | None = None
        self.lam_x: np.ndarray | None = None
        self.correction.reset()

    def _fallback(self) -> None:
        self.w = self.lam_g = self.lam_x = None
        self.correction.forget()

    def _control(self, x: np.ndarray, r_preview: np.ndarray) -> np.ndarray:
        ocp, model = self.ocp, self.model
        d, _ = self.correction.update(x)
        P = np.concatenate([x, r_preview[1 : ocp.N + 1].reshape(-1), self.u_prev, d, model.p_array])
        w0 = ocp.initial_guess(model, x, self.u_prev, d) if self.w is None else ocp.shift(self.w)
        w0[: ocp.nx] = x
        t0 = time.perf_counter()
        try:
            if self.name == "nlmpc":
                kw = (
                    {}
                    if self.lam_g is None
                    else {"lam_g0": ocp.shift_multipliers(self.lam_g), "lam_x0": ocp.shift(self.lam_x)}
                )
                sol = self.solver(x0=w0, p=P, lbx=ocp.lbw, ubx=ocp.ubw, lbg=0.0, ubg=0.0, **kw)
                stats = self.solver.stats()
                status, iterations = stats["return_status"], int(stats["iter_count"])
                self.last_info.update(solve_time=time.perf_counter() - t0, status=status, iterations=iterations)
                w = np.array(sol["x"]).ravel()
                if status not in IPOPT_OK:
                    raise NumericalTrouble(f"IPOPT: {status}")
                self.lam_g, self.lam_x = np.array(sol["lam_g"]).ravel(), np.array(sol["lam_x"]).ravel()
            else:
                w = np.array(self.solver(w0, P)).ravel()
                status, iterations = "rti", 1
        except NumericalTrouble:  # rti's failed QP or IPOPT's status (its statistics are already recorded)
            self.last_info.setdefault("status", "qp failed")
            self.last_info.update(solve_time=time.perf_counter() - t0, iterations=self.last_info.get("iterations", 1))
            raise
        except RuntimeError as exc:  # the QP solver's error_on_fail, or CasADi evaluation errors
            self.last_info.update(solve_time=time.perf_counter() - t0, status="error", iterations=0)
            raise NumericalTrouble(f"{self.name}: {str(exc).splitlines()[-1][:200]}") from None
        self.last_info.update(solve_time=time.perf_counter() - t0, status=status, iterations=iterations)
        if not np.all(np.isfinite(w)):
            raise NumericalTrouble(f"{self.name}: non-finite solution")
        self.w = w
        u = np.clip(w[ocp.u0], -self.u_max, self.u_max)
        self.correction.predict(x, u)
        return u


def make_nlmpc(model: Model, task: TrackingTask, cfg: NLMPCConfig) -> FullNMPC:
    return FullNMPC(model, task, cfg.ocp, name="nlmpc", max_iter=cfg.max_iter, tol=cfg.tol)


def make_rti(model: Model, task: TrackingTask, cfg: RTIConfig) -> FullNMPC:
    return FullNMPC(model, task, cfg.ocp, name="rti", qp_solver=cfg.qp_solver)
