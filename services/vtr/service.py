"""The vtr service: on every `state/joints`, publish `vtr`, the arms' state (q, J, hand position) and their VTR and
weights, both arms in one message."""

from __future__ import annotations

import logging

import numpy as np

from locoman.core import model as rm
from locoman.core.allocation import bimanual_weights
from locoman.core.ellipsoid import manipulability_ellipsoid
from locoman.core.vtr import estimate_beta_max, normalised_vtr, vtr_axes
from locoman.core.weights import VtrThresholds, weights
from locoman.schemas.config import VtrConfig
from locoman.schemas.messages import ArmsState, ArmState, JointState
from locoman.shell.checks import check_joint_state
from locoman.shell.service import Service

log = logging.getLogger("locoman")


class StateIndex:
    """Maps joint names of `state/joints` to indices; rebuilt only when the name list changes."""

    def __init__(self, wanted: dict[str, tuple[str, ...]]) -> None:
        self.wanted = wanted
        self.required = tuple(j for js in wanted.values() for j in js)
        self._names: list[str] | None = None
        self.idx: dict[str, np.ndarray] = {}

    def update(self, names: list[str]) -> str | None:
        if names == self._names:
            return None
        pos = {n: i for i, n in enumerate(names)}
        missing = [j for js in self.wanted.values() for j in js if j not in pos]
        if missing:
            return f"state/joints lacks joints {missing}"
        self.idx = {k: np.array([pos[j] for j in js]) for k, js in self.wanted.items()}
        self._names = list(names)
        return None


class VtrService(Service):
    def setup(self) -> None:
        self.kin = {a: rm.ArmKinematics(a) for a in rm.ARMS}
        self.index = StateIndex({**{a: rm.ARM_JOINTS[a] for a in rm.ARMS}, "torso": rm.TORSO_JOINTS})
        self.pub = self.publisher(self.keys.vtr)
        self.ell: dict[str, tuple[list, list]] = {}
        self.dt_ns = int(round(self.graph.dt * 1e9))
        self.on_params(self.cfg)
        self.subscribe(self.keys.state_joints, JointState, self._on_state, validate=self._check)

    def on_params(self, new: VtrConfig) -> None:
        self.th = {a: VtrThresholds(d=np.array(new.thresholds[a].d), delta=np.array(new.thresholds[a].delta))
                   for a in rm.ARMS}
        self.beta_max = {}
        if new.normalised:
            for a in rm.ARMS:
                if a in new.beta_max:
                    self.beta_max[a] = np.array(new.beta_max[a])
                else:
                    k = self.kin[a]
                    self.beta_max[a] = estimate_beta_max(lambda q, k=k: k.jacobian(q)[1], k.lower, k.upper,
                                                         n=2000, seed=0)
                    log.info("beta_max[%s] estimated: %s m/rad", a, np.round(self.beta_max[a], 4))

    def _check(self, m: JointState) -> str | None:
        return check_joint_state(m, self.index.required) or self.index.update(m.names)

    def _on_state(self, m: JointState) -> None:
        self.stamp_ns = m.stamp_ns
        q = np.asarray(m.q)
        torso_yaw = float(q[self.index.idx["torso"][0]])
        cfg = self.cfg
        res = {}
        for a in rm.ARMS:
            qa = q[self.index.idx[a]]
            p, J = self.kin[a].jacobian(qa)  # (3,), (3, N) in torso_2
            beta = vtr_axes(J)  # (3,) [m/rad], Eq. 4
            used = normalised_vtr(beta, self.beta_max[a]) if cfg.normalised else beta
            w = weights(used, self.th[a])  # Eq. 5
            res[a] = (qa, p, J, beta, used, w)
        w_obj = bimanual_weights(*(res[a][5] for a in rm.ARMS)).tolist()
        tick = m.stamp_ns // self.dt_ns
        arms = {}
        for a, (qa, p, J, beta, used, w) in res.items():
            # display only: refreshed at a lower rate (on the first tick of each period: ticks may be skipped)
            if a not in self.ell or tick // cfg.ellipsoid_every != self.ell[a][2]:
                radii, axes = manipulability_ellipsoid(J)
                self.ell[a] = (radii.tolist(), axes.tolist(), tick // cfg.ellipsoid_every)
            radii, axes, _ = self.ell[a]
            th = cfg.thresholds[a]
            arms[a] = ArmState(beta=beta.tolist(), beta_used=used.tolist(), w=w.tolist(), d=th.d, delta=th.delta,
                               radii=radii, axes=axes, p_ee=p.tolist(), J=J.tolist(), q=qa.tolist())
        self.pub.send(ArmsState, stamp_ns=m.stamp_ns, arms=arms, w_obj=w_obj, normalised=cfg.normalised,
                      torso_yaw=torso_yaw)
