"""Where a hand-eye 1-sigma comes from: corner noise, the robot's FK error, and the data's spread.

The formal covariance of a reprojection fit assumes the only error is independent corner noise.
Real rigs have errors that move a whole view at once (FK error, wrong intrinsics, a board that
is not flat), so 40 corners of one view are one sample, not 40, and the formal figure can be ten
times too small. Three components, each a (6, 6) covariance of (dt [m] in the parent frame,
dr [rad] about the pose's own axes), are kept apart so a user sees which one dominates:

- ``formal``: corner noise at the sigma_px the residuals imply (their variance factor), through
  the fit's sandwich ``A (J^T W C_px W^T J) A`` with A the inverse of the weighted normal matrix
  (robust weights included);
- ``fk``: the robot's configured FK accuracy, propagated the same way (``C_fk = Jp S Jp^T`` per
  view, Jp the residuals' Jacobian with respect to that view's robot pose);
- ``leave_k_out``: the delete-a-group jackknife over the views, ``(G - 1) / G sum (d_g - mean)^2``
  with d_g the solution without group g relative to the full one. It sees every error that is
  independent between views, modelled or not.

The reported 1-sigma per axis is the model's, ``sqrt(formal^2 + fk^2)``, unless the leave-k-out
variance exceeds it by more than the jackknife's own noise explains (its 95 % chi-square quantile
over G - 1 degrees of freedom: x1.72 in variance for 14 groups, x1.59 for 20); then it is the
leave-k-out spread, and the excess is reported as ``unmodelled``. So the model stands when the
data agree with it, and the data's own spread when they say the model misses something. Error that is the same in every view (a wrong focal length
shifts every view alike) is invisible to all three; only an independent reference shows it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from service.calibration.bundle import (
    ChainObservation,
    Loss,
    robust_weights,
    view_residual_jacobians,
)
from service.geometry import R_to_rvec
from service.vision.camera import CameraModel

Array = NDArray[np.float64]

#: Views per group are chosen so that at most this many re-solves run.
MAX_GROUPS = 20


@dataclass(frozen=True, slots=True, kw_only=True)
class PoseSigma:
    """Per-axis 1-sigma of a pose: translation (3,) mm in the parent frame, rotation (3,) deg."""

    translation_mm: Array = field(repr=False)
    rotation_deg: Array = field(repr=False)

    @classmethod
    def of(cls, cov6: Array) -> PoseSigma:
        """From a (6, 6) covariance of (dt [m], dr [rad])."""
        d = np.sqrt(np.clip(np.diag(cov6), 0.0, None))
        return cls(translation_mm=d[:3] * 1000.0, rotation_deg=np.degrees(d[3:]))

    @property
    def translation_norm_mm(self) -> float:
        """RMS length of the translation error."""
        return float(np.linalg.norm(self.translation_mm))

    @property
    def rotation_norm_deg(self) -> float:
        """RMS angle of the rotation error."""
        return float(np.linalg.norm(self.rotation_deg))

    def to_json(self) -> dict[str, Any]:
        return {
            "translation_mm": [float(v) for v in self.translation_mm],
            "rotation_deg": [float(v) for v in self.rotation_deg],
            "translation_norm_mm": self.translation_norm_mm,
            "rotation_norm_deg": self.rotation_norm_deg,
        }


@dataclass(frozen=True, slots=True, kw_only=True)
class PoseUncertainty:
    """The components of one unknown pose's 1-sigma and their combination (module docstring).

    ``leave_k_out`` and ``unmodelled`` are None when no jackknife ran; ``data_exceed_model``
    (6,) says per axis (tx, ty, tz, rx, ry, rz) where the leave-k-out spread was taken.
    """

    formal: PoseSigma
    fk: PoseSigma
    model: PoseSigma
    leave_k_out: PoseSigma | None
    unmodelled: PoseSigma | None
    total: PoseSigma
    data_exceed_model: tuple[bool, ...] = (False,) * 6

    @classmethod
    def combine(
        cls, cov_formal: Array, cov_fk: Array, cov_lko: Array | None, groups: int = 0
    ) -> PoseUncertainty:
        """Per axis as the module docstring says ((6, 6) inputs; ``groups``: the jackknife's G)."""
        model = np.diag(cov_formal) + np.diag(cov_fk)
        exceed = np.zeros(6, dtype=bool)
        if cov_lko is None:
            lko = None
            excess = None
            total = model
        else:
            lko = np.diag(cov_lko)
            exceed = lko > model * significant_ratio(groups)
            excess = np.where(exceed, lko - model, 0.0)
            total = np.where(exceed, lko, model)
        return cls(
            formal=PoseSigma.of(cov_formal),
            fk=PoseSigma.of(cov_fk),
            model=PoseSigma.of(np.diag(model)),
            leave_k_out=None if lko is None else PoseSigma.of(np.diag(lko)),
            unmodelled=None if excess is None else PoseSigma.of(np.diag(excess)),
            total=PoseSigma.of(np.diag(total)),
            data_exceed_model=tuple(bool(e) for e in exceed),
        )

    def warning(self, name: str, what: str = "views") -> str | None:
        """What to tell a user when the leave-k-out spread overruled the model, else None."""
        if not any(self.data_exceed_model) or self.leave_k_out is None:
            return None
        lt, lr = self.leave_k_out.translation_norm_mm, self.leave_k_out.rotation_norm_deg
        mt, mr = self.model.translation_norm_mm, self.model.rotation_norm_deg
        return (
            f"{name}: the leave-out spread over the {what} ({lt:.2f} mm / {lr:.3f} deg) is "
            f"{max(lt / max(mt, 1e-12), lr / max(mr, 1e-12)):.1f}x what corner noise and the "
            f"configured FK accuracy explain ({mt:.2f} mm / {mr:.3f} deg): an error the model "
            "leaves out (intrinsics, board flatness, robot accuracy) moves the views, and the "
            "reported 1-sigma is that spread"
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "formal": self.formal.to_json(),
            "fk": self.fk.to_json(),
            "model": self.model.to_json(),
            "leave_k_out": None if self.leave_k_out is None else self.leave_k_out.to_json(),
            "unmodelled": None if self.unmodelled is None else self.unmodelled.to_json(),
            "total": self.total.to_json(),
            "data_exceed_model": list(self.data_exceed_model),
        }


@dataclass(frozen=True, slots=True, kw_only=True)
class LeaveKOut:
    """How the jackknife ran: k views left out per group, G groups solved of those formed."""

    k: int
    groups: int
    groups_solved: int

    def to_json(self) -> dict[str, Any]:
        return {"k": self.k, "groups": self.groups, "groups_solved": self.groups_solved}


def significant_ratio(groups: int) -> float:
    """Variance ratio leave-k-out / model above which the model is taken to miss something.

    Under the model, (G - 1) lko^2 / model^2 is about chi-square with G - 1 degrees of freedom;
    its 95 % quantile over G - 1. ``groups`` < 2 gives infinity (never significant).
    """
    if groups < 2:
        return float("inf")
    return float(chi2.ppf(0.95, groups - 1) / (groups - 1))


def pose_delta(T_ref: Array, T: Array) -> Array:
    """(6,) (dt [m] parent frame, dr [rad] about T_ref's axes) with T = [R_ref Exp(dr) | t + dt]."""
    dt = T[:3, 3] - T_ref[:3, 3]
    dr = R_to_rvec(T_ref[:3, :3].T @ T[:3, :3])
    return np.concatenate([dt, dr])


def default_k(n_views: int) -> int:
    """Leave-one-out up to MAX_GROUPS views; beyond, groups of ceil(n / MAX_GROUPS)."""
    return max(1, -(-n_views // MAX_GROUPS))


def combine_X_Z(
    cov_formal: Array, cov_fk: Array, cov_lko: Sequence[Array] | None, lko: LeaveKOut | None
) -> tuple[PoseUncertainty, PoseUncertainty]:
    """X's and Z's uncertainties from the joint (12, 12) formal and robot covariances (X's
    (dt, dr) first) and the jackknife's (6, 6) covariances [X, Z] (None: it did not run)."""
    g = 0 if lko is None else lko.groups_solved
    lko_x, lko_z = (None, None) if cov_lko is None else (cov_lko[0], cov_lko[1])
    ux = PoseUncertainty.combine(cov_formal[:6, :6], cov_fk[:6, :6], lko_x, g)
    uz = PoseUncertainty.combine(cov_formal[6:, 6:], cov_fk[6:, 6:], lko_z, g)
    return ux, uz


def pose_warnings(named: Sequence[tuple[str, PoseUncertainty | None]], what: str) -> list[str]:
    """The warnings of each named uncertainty (None: not computed), ``what`` naming its samples."""
    out = []
    for name, u in named:
        w = None if u is None else u.warning(name, what)
        if w is not None:
            out.append(w)
    return out


def jackknife(
    n_views: int,
    k: int,
    solve: Callable[[list[int]], tuple[Array, ...] | None],
    reference: Sequence[Array],
) -> tuple[list[Array], LeaveKOut]:
    """Delete-a-group jackknife covariances (6, 6) of each pose in ``reference``.

    Groups interleave the views (view i goes to group i mod G), so a group is spread over the
    capture. ``solve(kept_indices)`` returns the poses, or None when the kept views cannot
    determine them (that group is skipped). Needs at least 3 solved groups.
    """
    if k < 1:
        raise ValueError("k must be at least 1")
    g = max(n_views // k, 1)
    deltas: list[list[Array]] = []
    for j in range(g):
        kept = [i for i in range(n_views) if i % g != j]
        out = solve(kept)
        if out is None:
            continue
        deltas.append([pose_delta(r, T) for r, T in zip(reference, out, strict=True)])
    info = LeaveKOut(k=k, groups=g, groups_solved=len(deltas))
    if len(deltas) < 3:
        raise ValueError(f"only {len(deltas)} of {g} leave-{k}-out solves succeeded")
    covs = []
    n = len(deltas)
    for p in range(len(reference)):
        D = np.stack([d[p] for d in deltas])
        D = D - D.mean(axis=0)
        covs.append((n - 1) / n * (D.T @ D))
    return covs, info


@dataclass(frozen=True, slots=True, kw_only=True)
class Linearisation:
    """A weighted least-squares fit linearised at its solution, per view.

    H_views (M, P, P): each view's J^T W J; scores (M, P): each view's J^T W r (their sum is
    about zero at the solution); meat_px, meat_fk (P, P): the pixel / FK error terms of the
    sandwich. Parameters are right perturbations, (dt [m], dr [rad]) per pose.
    """

    H_views: Array = field(repr=False)
    scores: Array = field(repr=False)
    meat_px: Array = field(repr=False)
    meat_fk: Array = field(repr=False)

    def covariances(self) -> tuple[Array, Array]:
        """(P, P) sandwich covariances of the corner-noise part and of the FK part."""
        try:
            A = np.linalg.inv(self.H_views.sum(axis=0))
        except np.linalg.LinAlgError:
            inf = np.full(self.meat_px.shape, np.inf)
            return inf, inf
        return A @ self.meat_px @ A, A @ self.meat_fk @ A

    def leave_k_out(
        self, k: int, usable: Callable[[list[int]], bool] | None = None
    ) -> tuple[Array, LeaveKOut]:
        """(P, P) delete-a-group jackknife covariance of one Gauss-Newton step per group.

        Without group g the solution moves by ``-(H - H_g)^-1 (sum_i s_i - s_g)`` to first
        order (the one-step jackknife): every group's leverage counts, no re-solve. Groups
        whose remaining views cannot determine the parameters (``usable(kept)`` False, or a
        singular normal matrix) are skipped.
        """
        n = self.scores.shape[0]
        g = max(n // k, 1)
        H = self.H_views.sum(axis=0)
        s_all = self.scores.sum(axis=0)
        deltas = []
        for j in range(g):
            out = np.arange(n) % g == j
            if usable is not None and not usable([i for i in range(n) if not out[i]]):
                continue
            Hk = H - self.H_views[out].sum(axis=0)
            if np.linalg.cond(Hk) > 1e12:
                continue
            deltas.append(-np.linalg.solve(Hk, s_all - self.scores[out].sum(axis=0)))
        info = LeaveKOut(k=k, groups=g, groups_solved=len(deltas))
        if len(deltas) < 3:
            raise ValueError(f"only {len(deltas)} of {g} leave-{k}-out steps were determined")
        D = np.stack(deltas)
        D = D - D.mean(axis=0)
        m = len(deltas)
        return (m - 1) / m * (D.T @ D), info


def chain_linearisation(
    camera: CameraModel,
    X: Array,
    Z: Array,
    T_base_ee: Sequence[Array],
    observations: Sequence[ChainObservation],
    *,
    sigma_px: float,
    robot_sigma: tuple[float, float] | None,
    loss: Loss,
    f_scale_sigma: float = 3.0,
) -> Linearisation:
    """The hand-eye chain's fit over [X (dt, dr), Z (dt, dr)] (P = 12) linearised at (X, Z).

    Whitened and robustly weighted as ``bundle.refine_chain`` fits (one free camera and the
    board); the corner-noise and FK parts are each the sandwich of its own error covariance.
    """
    m = len(observations)
    H_views = np.zeros((m, 12, 12))
    scores = np.zeros((m, 12))
    meat_px = np.zeros((12, 12))
    meat_fk = np.zeros((12, 12))
    D = None
    if robot_sigma is not None:
        st, sr = robot_sigma
        D = np.array([st**2] * 3 + [sr**2] * 3)
    for i, o in enumerate(observations):
        r, Jc, Jb, Jp = view_residual_jacobians(
            camera, X, T_base_ee[o.pose], o.link, Z, o, robot=D is not None
        )
        n = r.shape[0]
        C_px = np.eye(n) * sigma_px**2
        C_fk = (Jp * D) @ Jp.T if D is not None and o.link != "same" else np.zeros((n, n))
        W = np.linalg.inv(np.linalg.cholesky(C_px + C_fk))
        w = robust_weights(W @ r, loss, f_scale_sigma)
        B = W * w[:, None]
        Jw = B @ np.hstack([Jc, Jb])
        H_views[i] = Jw.T @ Jw
        scores[i] = Jw.T @ (B @ r)
        P = Jw.T @ B
        meat_px += P @ C_px @ P.T
        meat_fk += P @ C_fk @ P.T
    return Linearisation(H_views=H_views, scores=scores, meat_px=meat_px, meat_fk=meat_fk)
