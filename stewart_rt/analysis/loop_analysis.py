"""Linearised discrete loop of the sliding-mode controllers, one leg, with the actuation delay (docs/control.md).

Near the sliding surface the semi-implicit super-twisting step is linear (|s| ≤ φ: r = w + γ s/dt,
w⁺ = w + α s/dt), so, about rest and per decoupled direction, the sampled loop is linear:

- plant: q̈ = κ u(t − d) with a zero-order hold, κ = A_N / A_true the model's mass ratio in that
  direction (1 nominal; ≈ 1/7.25 for the 200 kg payload in translation), d = 0 or one tick;
- controller: the compiled law (mode 4 or 5) with its velocity filter, integrators, super-twisting
  state and, for pb-sismc-ap, the prediction over ``predict_ticks`` (with its disturbance
  estimate δ̂ when ``predict_disturbance_hz`` > 0).

:func:`spectral_radius` builds the one-tick map column by column (it is linear) and returns its
largest |eigenvalue|: < 1 means the linearised delayed loop is asymptotically stable at that κ.
This is the check behind the design argument in docs/control.md; the nonlinear runs confirm it.
"""

from __future__ import annotations

import math

import numpy as np

from stewart_rt.core.gains import ControllerGains

# state: q, v (plant); q_prev, q_prev2, V, e_int, sigma, w, acc1, acc2, acc3, dhat (controller)
_N = 12


def _step(x: np.ndarray, g: ControllerGains, dt: float, kappa: float, delayed: bool, predict: bool) -> np.ndarray:
    q, v, q_prev, q_prev2, V, e_int, sigma, w, acc1, acc2, acc3, dhat = x
    kp, kd, ki = g.kp[0], g.kd[0], g.ki[0]
    alpha, gamma = g.st_alpha[0], g.st_gamma[0]
    fc = g.velocity_filter_hz
    a_f = 1.0 - math.exp(-2.0 * math.pi * fc * dt) if fc > 0 else 1.0
    V = V + a_f * ((q - q_prev) / dt - V)
    fd = g.predict_disturbance_hz if predict else 0.0
    if fd > 0:
        beta = 1.0 - math.exp(-2.0 * math.pi * fd * dt)
        dhat = dhat + beta * ((q - 2.0 * q_prev + q_prev2) / (dt * dt) - 0.5 * (acc2 + acc3) - dhat)
    else:
        dhat = 0.0  # unused: kept at 0 so it adds no eigenvalue
    h = g.predict_ticks * dt if predict else 0.0
    if h > 0:
        v_now = V + 0.5 * dt * (acc2 + dhat)
        q_hat, v_hat = q + h * v_now + 0.5 * h * h * (acc1 + dhat), v_now + h * (acc1 + dhat)
    else:
        q_hat, v_hat = q, V
    e, ed = -q_hat, -v_hat  # reference at rest
    e_int = e_int + e * dt
    sigma = sigma + (kp * e + ki * e_int) * dt
    s = ed + kd * e + sigma
    acc = kp * e + kd * ed + ki * e_int + w + gamma * s / dt
    w = w + alpha * s / dt
    u = acc1 if delayed else acc  # what acts on the plant over the next tick
    q_new = q + dt * v + 0.5 * dt * dt * kappa * u
    v_new = v + dt * kappa * u
    return np.array([q_new, v_new, q, q_prev, V, e_int, sigma, w, acc, acc1, acc2, dhat])


def spectral_radius(
    gains: ControllerGains, rate_hz: float, kappa: float, *, delayed: bool = True, predict: bool = True
) -> float:
    """Largest |eigenvalue| of the linearised one-leg loop (see the module docstring)."""
    dt = 1.0 / rate_hz
    M = np.column_stack([_step(np.eye(_N)[i], gains, dt, kappa, delayed, predict) for i in range(_N)])
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def disturbance_gain(
    gains: ControllerGains,
    rate_hz: float,
    kappa: float,
    omega_rad_s: float,
    *,
    delayed: bool = True,
    predict: bool = True,
) -> float:
    """|e/δ| of the linearised one-leg loop at ``omega_rad_s``: the steady error amplitude (m) per
    unit amplitude of a sinusoidal acceleration disturbance δ (m/s²) on the plant, which is a
    matched force d over the true mass (δ = d/A_true). Meaningful only where :func:`spectral_radius` < 1."""
    dt = 1.0 / rate_hz
    M = np.column_stack([_step(np.eye(_N)[i], gains, dt, kappa, delayed, predict) for i in range(_N)])
    N = np.zeros(_N)
    N[0], N[1] = 0.5 * dt * dt, dt  # δ held over the tick, on the plant's q and v
    z = np.exp(1j * omega_rad_s * dt)
    x = np.linalg.solve(z * np.eye(_N) - M, N)
    return float(abs(x[0]))  # e = −q with the reference at rest


def stable_mass_ratios(
    gains: ControllerGains, rate_hz: float, kappas: np.ndarray, *, delayed: bool = True, predict: bool = True
) -> np.ndarray:
    """Spectral radius at each κ of ``kappas``."""
    return np.array([spectral_radius(gains, rate_hz, k, delayed=delayed, predict=predict) for k in kappas])
