"""Linear covariance analysis of a (possibly mis-modelled) filter against the full truth.

The classic truth-model/filter-model sensitivity analysis (Maybeck 1979, ch. 6; Gelb 1974,
ch. 7) for the closed-loop error-state EKF of :mod:`insim.navigation.ekf`. The augmented
state is

    z = [dn (9) | t (the truth's sensor and lever-arm errors) | u (minus the filter's block
         estimates) | g (the GNSS Gauss-Markov error, 3, when the truth has one)]

with ``dn`` the true navigation error (estimate minus truth), ``t`` the truth's error states
of :func:`insim.analysis.budget.sources.truth_blocks` (deviations from the nominal lever arm
for the lever arm) and ``u_b = -(x_est_b - x_nom_b)``, one 3-vector per block of the filter
model, the lever arm included. Between updates the compensated increments carry ``t_q - e_q``,
the truth's total error of each quantity ``q`` less the filter's total estimate of it, so

    z' = F_z z + w,    F_z = [[F_nn, F_nt, F_nu, 0], [0, F_tt, 0, 0], [0, 0, F_uu, 0],
                              [0, 0, 0, -I / tau_g]]

where ``[F_nn, F_nt; 0, F_tt]`` is the error dynamics of a model whose blocks are the truth's
and ``[F_nn, F_nu; 0, F_uu]`` that of the filter model (a Gauss-Markov estimate decays with
the filter's tau, a random-walk one is held): negating the estimates makes ``F_z`` the F of one
model with the truth's blocks followed by the filter's, so the filter's own pieces
(:func:`insim.navigation.ekf.transition_matrix`, :func:`insim.navigation.kalman.propagate`)
give ``Phi_z``, ``Q_d`` and the filter's ``Phi``, ``Q_d`` as its sub-blocks. ``w`` is the
truth's process noise: white noise on ``dv`` and ``phi``, the random walks and the
Gauss-Markov drivers. The filter's estimates get none.

At a GNSS epoch the filter forms ``z_k = H_f x_f + v`` with ``x_f = S z`` its own error state
(the navigation error, and per block the truth parts it stands for,
:func:`insim.navigation.error_state.truth_parts`, plus ``u_b``), so ``z_k = H_z z + v`` with
``H_z = H_f S`` plus ``-I`` on ``g``. The gain ``K_k = P_f H_f^T (H_f P_f H_f^T + R_f)^-1`` is
the filter's, from its own covariance ``P_f`` propagated with its own model along the same
trajectory (what the EKF computes), and the closed-loop reset takes ``K_k z_k`` off the
navigation error and adds it to the estimates, i.e. ``z <- z - K_z z_k`` with ``K_z`` the
filter's gain rows on ``dn`` and ``u``. The true covariance then follows

    P <- Phi_z P Phi_z^T + Q_d,        P <- (I - K_z H_z) P (I - K_z H_z)^T + K_z R K_z^T

with ``R`` the truth's white GNSS noise (the filter's ``R_f`` only enters the gain). The
recursion is linear in ``(P_0, Q, R)`` and the sources are independent, so the covariance of
every source alone, propagated with the same gains, adds up to the total
(:attr:`CovarianceBudget.total` is propagated directly, with everything on, as a check).
For a matched model (the truth's processes exactly those of the filter, e.g. m15 against the
tactical preset) ``S P S^T = P_f``.

Linearisation: about the true trajectory (exact increments, the truth's attitude, position
and velocity at the start of every propagation interval), with the nominal lever arm in H.
Propagation intervals are those of the EKF (every ``cov_every`` samples, and at every
record and GNSS epoch); an epoch between two IMU samples is taken at the nearest one.

References
----------
.. [1] P. S. Maybeck, *Stochastic Models, Estimation, and Control*, Vol. 1, Academic Press,
       1979, ch. 6 (performance analysis of filters with reduced-order or mis-modelled
       models: the truth model, the filter model and the true error covariance).
.. [2] A. Gelb (ed.), *Applied Optimal Estimation*, MIT Press, 1974, ch. 7 (sensitivity
       analysis and error budgets).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...base.records import nearest_index, pack, record_indices
from ...base.rotations import euler_to_dcm
from ...navigation import ekf, kalman
from ...navigation.error_state import ATT, N_NAV, NAV, VEL, Block, FilterModel, truth_parts
from ...simulation import gnss as gnss_sim
from ...simulation import scenario
from ..observability import position_jacobian
from .quantities import from_covariance
from .sources import active_sources, check_source, check_supported, source_statistics, truth_blocks

_PART_SOURCE = {"constant": "bias", "random_walk": "rw", "gauss_markov": "gm", "scale": "scale"}


@dataclass
class Layout:
    """Where everything sits in the augmented state ``z`` (module docstring).

    ``combined`` the model whose F is ``F_z`` without the GNSS states (the truth's blocks,
    then the filter's); ``truth`` the truth blocks by source, their slices ``truth_slices``;
    ``filter_index`` (n_f,) the positions of the filter's states (its navigation states and
    its estimates ``u``) in ``z``; ``gnss`` the slice of the GNSS Gauss-Markov states (None
    without them); ``S`` (n_f, n) the map ``x_f = S z``.
    """

    model: FilterModel
    truth: list[tuple[str, Block]]
    combined: FilterModel
    n: int
    truth_slices: dict[str, slice]
    filter_index: np.ndarray
    gnss: slice | None
    gnss_tau: float
    S: np.ndarray = field(repr=False)

    @classmethod
    def build(cls, model: FilterModel, spec: scenario.ScenarioSpec) -> Layout:
        truth = truth_blocks(spec)
        tblocks = [b for _, b in truth]
        combined = FilterModel("augmented", tblocks + [Block(b.quantity, b.process, tau=b.tau)
                                                       for b in model.blocks],
                               np.zeros(N_NAV), 0.0, 0.0)
        n_comb = combined.n_states
        has_gm = max(spec.gnss.gm_sd_ned) > 0
        gnss = slice(n_comb, n_comb + 3) if has_gm else None
        n = n_comb + (3 if has_gm else 0)
        slices = {s: slice(o, o + 3) for (s, _), o in zip(truth, combined.offsets, strict=False)}
        u0 = N_NAV + 3 * len(truth)
        filter_index = np.concatenate([np.arange(N_NAV), np.arange(u0, n_comb)])
        S = np.zeros((model.n_states, n))
        S[np.arange(model.n_states), filter_index] = 1.0
        for i, (b, o) in enumerate(zip(model.blocks, model.offsets, strict=True)):
            sensor = b.quantity.split("_")[0]
            for part in truth_parts(model.blocks, i):
                src = "lever_arm" if part == "lever_arm" else f"{sensor}_{_PART_SOURCE[part]}"
                if src in slices:
                    S[o:o + 3, slices[src]] += np.eye(3)
        return cls(model, truth, combined, n, slices, filter_index, gnss,
                   float(spec.gnss.gm_tau_s), S)

    def transition(self, nav0, dtheta, dv, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``(Phi_z, A_z = F_z T)`` over one propagation interval of increments (k, 3) from
        the navigation state ``nav0`` (10,): ``Phi_z`` by the filter's own pieces over the
        whole interval, ``A_z`` recovered from it (:func:`generator`)."""
        k = len(dtheta)
        T = k * dt
        Phi = np.zeros((self.n, self.n))
        nc = self.combined.n_states
        Phi[:nc, :nc] = ekf.transition_matrix(self.combined, nav0, dtheta, dv, dt, cov_every=k)
        A = np.zeros_like(Phi)
        A[:nc, :nc] = generator(Phi[:nc, :nc])
        if self.gnss is not None:
            a = -T / self.gnss_tau
            idx = np.arange(self.gnss.start, self.gnss.stop)
            A[idx, idx] = a
            Phi[idx, idx] = 1.0 + a + 0.5 * a * a
        return Phi, A

    def noise(self, spec: scenario.ScenarioSpec, source: str) -> tuple[np.ndarray, np.ndarray,
                                                                         np.ndarray]:
        """``(P0 (n,), qc (n,), R (3,))`` of one source alone: its initial variances, its
        continuous process-noise PSDs and its white GNSS variances, in ``z``."""
        check_source(source)
        p0, qc, r = np.zeros(self.n), np.zeros(self.n), np.zeros(3)
        if source == "init_nav":
            p0[NAV] = np.asarray(spec.nav_sd, float) ** 2
        elif source == "lever_arm":
            p0[self.truth_slices[source]] = spec.lever_arm_sd**2
        elif source == "gnss_white":
            r[:] = np.asarray(spec.gnss.sd_ned, float) ** 2
        elif source == "gnss_gm":
            if self.gnss is not None:
                v = np.asarray(spec.gnss.gm_sd_ned, float) ** 2
                p0[self.gnss], qc[self.gnss] = v, 2.0 * v / spec.gnss.gm_tau_s
        else:
            var0, psd = source_statistics(spec, source)
            if source.endswith("_white"):
                qc[ATT if source.startswith("gyro") else VEL] = psd
            elif source in self.truth_slices:
                p0[self.truth_slices[source]], qc[self.truth_slices[source]] = var0, psd
        return p0, qc, r

    def measurement(self, H_f: np.ndarray) -> np.ndarray:
        """``H_z`` (3, n) from the filter's ``H_f`` (3, n_f): ``H_f S``, and ``-I`` on the GNSS
        Gauss-Markov error (the measured position carries it; ``z = predicted - measured``)."""
        H = H_f @ self.S
        if self.gnss is not None:
            H[:, self.gnss] = -np.eye(3)
        return H

    def gain(self, K_f: np.ndarray) -> np.ndarray:
        """``K_z`` (n, 3): the filter's gain rows at its states' positions in ``z``."""
        K = np.zeros((self.n, K_f.shape[1]))
        K[self.filter_index] = K_f
        return K


def generator(Phi: np.ndarray, max_iter: int = 50) -> np.ndarray:
    """``A`` with ``Phi = I + A + A^2 / 2`` (the filter's transition of ``A = F T``,
    :func:`insim.navigation.kalman.transition`), by the fixed point ``A <- X - A^2 / 2``,
    ``X = Phi - I``. The error-state ``A`` is a nilpotent chain (bias to attitude to velocity
    to position) plus terms of order Earth rate times T, so a handful of iterations reach
    round-off; RuntimeError if it does not converge."""
    X = Phi - np.eye(len(Phi))
    A = X.copy()
    tol = 1e-15 * max(np.max(np.abs(X)), 1e-300)
    for _ in range(max_iter):
        A_new = X - 0.5 * (A @ A)
        if np.max(np.abs(A_new - A)) <= tol:
            return A_new
        A = A_new
    raise RuntimeError("the transition's generator did not converge")


@dataclass
class CovarianceBudget:
    """The true error covariance of one filter model, by source, at the records.

    ``time`` (m,) s and ``record_index`` (m,) the records (those of
    :func:`insim.base.records.record_indices`: where :func:`insim.navigation.ekf.run`
    records at ``rate_hz``, after any update); ``sources`` (S,); per source ``nav_var`` (S,
    m, 9) the true navigation error variances and ``att_cov`` (S, m, 3, 3) the attitude-error
    covariance; ``total_nav_var`` (m, 9), ``total_att_cov`` (m, 3, 3) the same propagated
    with every source on at once; ``filter_nav_var``, ``filter_att_cov`` what the filter
    believes (its own ``P_f``); ``C_bn`` (m, 3, 3) the true attitude; ``P_end`` (S, n, n) and
    ``total_P_end`` (n, n) the augmented covariances and ``filter_P_end`` (n_f, n_f) the
    filter's at the last record; ``layout`` the augmented state's :class:`Layout`.
    """

    model: str
    sources: list[str]
    time: np.ndarray
    record_index: np.ndarray
    nav_var: np.ndarray
    att_cov: np.ndarray
    total_nav_var: np.ndarray
    total_att_cov: np.ndarray
    filter_nav_var: np.ndarray
    filter_att_cov: np.ndarray
    C_bn: np.ndarray
    P_end: np.ndarray
    total_P_end: np.ndarray
    filter_P_end: np.ndarray
    layout: Layout = field(repr=False)

    @property
    def mse(self) -> np.ndarray:
        """MSE (S, m, 4) of the quantities (:data:`.quantities.QUANTITIES`) per source."""
        return from_covariance(self.nav_var, self.att_cov, self.C_bn[None])

    @property
    def total_mse(self) -> np.ndarray:
        """MSE (m, 4) of the directly propagated total."""
        return from_covariance(self.total_nav_var, self.total_att_cov, self.C_bn)

    @property
    def filter_mse(self) -> np.ndarray:
        """MSE (m, 4) the filter's own covariance claims."""
        return from_covariance(self.filter_nav_var, self.filter_att_cov, self.C_bn)

    def scored(self, skip_s: float) -> np.ndarray:
        """Mask (m,) of the records at or after ``skip_s`` from the start (what a run's RMS
        averages, :func:`insim.analysis.metrics.run_metrics`)."""
        return self.time - self.time[0] >= skip_s

    def summary(self, skip_s: float = 0.0) -> dict[str, np.ndarray]:
        """``{"end": (S, 4), "mean": (S, 4)}``: per source the MSE at the last record and
        its mean over the records after ``skip_s`` (the square of the RMS over the flight);
        with ``"total_end"``, ``"total_mean"`` and ``"filter_end"``, ``"filter_mean"`` (4,)."""
        w = self.scored(skip_s)
        mse, tot, fil = self.mse, self.total_mse, self.filter_mse
        return {"end": mse[:, -1], "mean": mse[:, w].mean(1), "total_end": tot[-1],
                "total_mean": tot[w].mean(0), "filter_end": fil[-1], "filter_mean": fil[w].mean(0)}

    def true_filter_covariance(self, P=None) -> np.ndarray:
        """``S P S^T``: the true covariance of the filter's own error state (default from the
        total at the last record); equal to ``filter_P_end`` for a matched model."""
        P = self.total_P_end if P is None else P
        return self.layout.S @ P @ self.layout.S.T


def boundaries(n: int, stops, cov_every: int) -> np.ndarray:
    """Ends of the propagation intervals over samples ``0..n``: the EKF's rule, a
    propagation every ``cov_every`` samples since the last one and at every one of ``stops``
    (records and GNSS epochs). Returns the sorted sample indices, 0 and ``n`` included."""
    stops = np.unique(np.concatenate([[0, n], np.asarray(stops, np.int64)]))
    out = [np.arange(a, b, cov_every) for a, b in zip(stops[:-1], stops[1:], strict=True)]
    return np.concatenate(out + [[n]]).astype(np.int64)


def covariance_budget(model: FilterModel, spec: scenario.ScenarioSpec, sources=None,
                      filter_gnss_sd=None, rate_hz: float = ekf.RECORD_HZ,
                      cov_every: int = 25) -> CovarianceBudget:
    """The true error covariance of ``model`` against the truth ``spec``, source by source.

    Parameters
    ----------
    model : the filter model (its blocks and tuning: P0, PSDs, Gauss-Markov taus).
    spec : the truth (trajectory, IMU, GNSS, initial and lever-arm errors) of
        :func:`insim.simulation.scenario.build`; its GNSS epochs, outages and lever arm are
        the filter's too.
    sources : the sources to split (:data:`.sources.SOURCES`); default every source the truth
        has (:func:`.sources.active_sources`).
    filter_gnss_sd : (3,) NED sds (m) of the filter's R; default the truth's ``sd_ned`` (as
        in a simulation, where they are one and the same).
    rate_hz, cov_every : the record rate and the propagation interval of the EKF run
        compared with (:func:`insim.navigation.ekf.run`).
    """
    check_supported(spec)
    sources = active_sources(spec) if sources is None else list(sources)
    for s in sources:
        check_source(s)
    lay = Layout.build(model, spec)
    trajectory, exact = scenario.truth_for(spec)
    time, dt = exact.time, exact.dt
    n_samples = len(time) - 1
    g_t = gnss_sim.epochs(spec.gnss, time[0], time[-1])
    rec, _ = record_indices(time, g_t, rate_hz)
    upd = np.bincount(nearest_index(time, g_t), minlength=n_samples + 1) if len(g_t) else \
        np.zeros(n_samples + 1, np.int64)
    bounds = boundaries(n_samples, np.concatenate([rec, np.flatnonzero(upd)]), cov_every)
    truth = scenario.truth_at(trajectory, time, bounds)
    C_all = euler_to_dcm(truth.rph)
    navs = [pack(truth.lla[j], truth.vel_n[j], C_all[j]) for j in range(len(bounds))]
    noise = [lay.noise(spec, s) for s in sources]
    every = [lay.noise(spec, s) for s in active_sources(spec)]
    total = tuple(sum(x[i] for x in every) for i in range(3))
    p0s = np.array([x[0] for x in noise] + [total[0]]).reshape(-1, lay.n)
    qcs = np.array([x[1] for x in noise] + [total[1]]).reshape(-1, lay.n)
    rs = np.array([x[2] for x in noise] + [total[2]]).reshape(-1, 3)
    P = np.stack([np.diag(p) for p in p0s])
    _, _, _, _, qc_f, P_f = model.arrays()
    fi = lay.filter_index
    R_f = np.diag(np.asarray(spec.gnss.sd_ned if filter_gnss_sd is None else filter_gnss_sd,
                             float) ** 2)
    est = np.zeros(model.n_states)
    est[model.slice("lever_arm")] = spec.gnss.lever_arm_b
    n, nf, m = lay.n, model.n_states, len(rec)
    w1, w2, v1, v2 = np.zeros((n, n)), np.zeros((n, n)), np.zeros((nf, nf)), np.zeros((nf, nf))
    nav_var, att_cov = np.zeros((len(P), m, 9)), np.zeros((len(P), m, 3, 3))
    f_var, f_att = np.zeros((m, 9)), np.zeros((m, 3, 3))
    is_rec = np.zeros(n_samples + 1, bool)
    is_rec[rec] = True
    jr = 0

    def store(j):
        nav_var[:, j] = np.einsum("sii->si", P[:, NAV, NAV])
        att_cov[:, j] = P[:, ATT, ATT]
        f_var[j], f_att[j] = np.diag(P_f)[NAV], P_f[ATT, ATT]

    if is_rec[0]:
        store(0)
        jr = 1
    for j in range(len(bounds) - 1):
        k0, k1 = bounds[j], bounds[j + 1]
        T = (k1 - k0) * dt
        Phi, A = lay.transition(navs[j], exact.dtheta[k0:k1], exact.dv[k0:k1], dt)
        for s in range(len(P)):
            kalman.propagate(P[s], Phi, A, qcs[s], T, w1, w2)
        kalman.propagate(P_f, np.ascontiguousarray(Phi[np.ix_(fi, fi)]),
                         np.ascontiguousarray(A[np.ix_(fi, fi)]), qc_f, T, v1, v2)
        for _ in range(upd[k1]):
            H_f = position_jacobian(model, navs[j + 1], est)
            PHt = P_f @ H_f.T
            K_f = np.linalg.solve(H_f @ PHt + R_f, PHt.T).T
            kalman.joseph_update(P_f, H_f, R_f, np.zeros(3))
            H, K = lay.measurement(H_f), lay.gain(K_f)
            KH = K @ H
            P = _joseph(P, KH, K, rs)
        if is_rec[k1]:
            store(jr)
            jr += 1
    C_rec = euler_to_dcm(scenario.truth_at(trajectory, time, rec).rph)
    S = len(sources)
    return CovarianceBudget(model.name, list(sources), time[rec], rec, nav_var[:S], att_cov[:S],
                            nav_var[S], att_cov[S], f_var, f_att, C_rec, P[:S].copy(),
                            P[S].copy(), P_f.copy(), lay)


def _joseph(P: np.ndarray, KH: np.ndarray, K: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``(I - KH) P (I - KH)^T + K diag(r) K^T`` for a stack ``P`` (s, n, n) and per-member
    white variances ``r`` (s, 3), by the rank-3 expansion (symmetrised)."""
    KHP = KH @ P
    out = P - KHP - np.swapaxes(KHP, 1, 2) + KHP @ KH.T
    out += np.einsum("ia,sa,ja->sij", K, r, K)
    return 0.5 * (out + np.swapaxes(out, 1, 2))
