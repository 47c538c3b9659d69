"""The measurement chain: what the cell's instruments report, deterministic per seed.

Sensor dynamics (MAF first-order lag with T90, thermocouples with flow-dependent lag)
are states of the integrator; this module adds what is read out on top:

* MAF: gain error, pulsation at firing frequency, cycle-to-cycle variation, noise
  relative to the reading;
* pressures: gauge transducers (noise = fraction of span, the low-range one on p1)
  plus the absolute ambient sensor; reported ABSOLUTE, gauge + ambient reading, as
  the schema requires; p_im also carries the firing ripple and cycle-to-cycle variation;
* thermocouples: their lagged states plus noise; speed and turbo speed with noise.

The ``cell`` profile adds a MAF over-reading from reverse flow and pulsation at low
speed and high load, a slow zero drift of each gauge transducer (the low-range p1
transducer drifts in proportion to its span), and larger cycle-to-cycle variation at
low speed.

Noise is counter-based (a splitmix64 hash of seed, channel and the integrator step
count), so a reading depends only on the seed and the simulated time, never on how
often or in which order ``sensors()`` is called.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from simulator import layout as L
from simulator.model import CompiledEngine

# readout order: the schema's sensor channels, then its actuator channels
CHANNELS = ("speed_rpm", "mdot_maf_kg_s", "p_amb_pa", "t_amb_k", "p1_pa", "t1_k", "p2_pa",
            "t2_k", "t_c_out_k", "p_im_pa", "t_im_k", "p_em_pa", "t_em_k", "n_tc_rpm",
            "throttle_deg", "wastegate", "ivo_deg", "evc_deg", "speed_demand_rpm")

# noise parameters (array N_*), filled from the engine file by noise_params()
(N_MAF_GAIN, N_MAF_NOISE, N_MAF_PULSE, N_P1_SIG, N_P_SIG, N_PAMB_SIG, N_RIPPLE, N_CCV,
 N_TC_SIG, N_SPEED_SIG, N_NTC_SIG, N_TAMB, N_PAMB, N_NCYL, N_DT,
 N_MAF_BIAS, N_DRIFT_PA, N_DRIFT_PERIOD, N_CCV_1000, N_P1_SPAN_RATIO, N_SIZE) = range(21)

_M64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def noise_params(ce: CompiledEngine) -> np.ndarray:
    se = ce.eng.sensors
    q = np.zeros(N_SIZE)
    q[N_MAF_GAIN] = se.maf_gain_error
    q[N_MAF_NOISE] = se.maf_noise_frac
    q[N_MAF_PULSE] = se.maf_pulsation_frac
    q[N_P1_SIG] = se.pressure_noise_frac_of_range * se.p1_range_pa
    q[N_P_SIG] = se.pressure_noise_frac_of_range * se.p_range_pa
    q[N_PAMB_SIG] = se.p_amb_noise_pa
    q[N_RIPPLE] = se.firing_ripple_frac
    q[N_CCV] = se.cycle_variation_frac
    q[N_TC_SIG] = se.tc_noise_k
    q[N_SPEED_SIG] = se.speed_noise_rpm
    q[N_NTC_SIG] = se.turbo_speed_noise_rpm
    q[N_TAMB] = ce.eng.ambient.t_amb_k
    q[N_PAMB] = ce.eng.ambient.p_amb_pa
    q[N_NCYL] = ce.eng.geometry.cylinders
    q[N_DT] = ce.P[L.P_DT]
    q[N_P1_SPAN_RATIO] = se.p1_range_pa / se.p_range_pa
    cr = ce.eng.realism
    if cr is not None:
        q[N_MAF_BIAS] = cr.maf_pulsation_bias_at_1000rpm
        q[N_DRIFT_PA] = cr.pressure_drift_pa
        q[N_DRIFT_PERIOD] = cr.pressure_drift_period_s
        q[N_CCV_1000] = cr.cycle_variation_at_1000rpm_frac
    return q


@njit(cache=True)
def _phase(seed, channel):
    """A fixed phase in [0, 2 pi) per seed and channel (the drift's starting point)."""
    h = _splitmix(np.uint64(seed) * np.uint64(7919) + np.uint64(channel) + np.uint64(4242))
    return float(h >> np.uint64(11)) * (2.0 * math.pi / 9007199254740992.0)


@njit(cache=True)
def _drift(q, seed, channel, t):
    """Slow zero drift of a gauge transducer [Pa] (cell profile; 0 otherwise)."""
    if q[N_DRIFT_PA] <= 0.0:
        return 0.0
    return q[N_DRIFT_PA] * math.sin(2.0 * math.pi * t / q[N_DRIFT_PERIOD] + _phase(seed, channel))


@njit(cache=True)
def _splitmix(z):
    z = z + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True)
def gauss(seed, channel, counter):
    """Standard normal number, a pure function of (seed, channel, counter) (Box-Muller)."""
    h = _splitmix(np.uint64(seed) * np.uint64(1000003) + np.uint64(channel))
    h = _splitmix(h ^ np.uint64(counter))
    h2 = _splitmix(h)
    u1 = (float(h >> np.uint64(11)) + 1.0) * (1.0 / 9007199254740993.0)
    u2 = float(h2 >> np.uint64(11)) * (1.0 / 9007199254740992.0)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@njit(cache=True)
def read_sensors(x, cells, lay, q, seed, out):
    """Fill ``out`` (len(CHANNELS)) with the instrument readings of state ``x``."""
    os_ = lay[L.Y_OFF_S]
    nc = lay[L.Y_NC]
    k = np.int64(x[os_ + L.S_STEPS])
    t = k * q[N_DT]
    n = x[os_ + L.S_N]
    phase = 2.0 * math.pi * q[N_NCYL] * max(n, 0.0) / 120.0 * t
    cycle = np.int64(math.floor(t * max(n, 1.0) / 120.0))  # engine-cycle index
    ccv_frac = max(q[N_CCV], q[N_CCV_1000] * 1000.0 / max(n, 300.0))
    ccv = ccv_frac * gauss(seed, 99, cycle)
    p_amb = q[N_PAMB]
    p_amb_read = p_amb + q[N_PAMB_SIG] * gauss(seed, 2, k)
    c1, ip2, im, iem = lay[L.Y_C1], lay[L.Y_P2], lay[L.Y_IM], lay[L.Y_EM]
    out[0] = n + x[os_ + L.S_N_OSC] + q[N_SPEED_SIG] * gauss(seed, 0, k)
    pim = L.R_AIR * x[nc + im] / cells[im, L.C_V]
    # reverse flow and pulsation make a real meter over-read at low speed and high load
    maf_bias = q[N_MAF_BIAS] * (pim / p_amb) ** 2 * (1000.0 / max(n, 300.0)) ** 2
    out[1] = x[os_ + L.S_MAF_F] * (1.0 + q[N_MAF_GAIN] + maf_bias) * (
        1.0 + q[N_MAF_PULSE] * math.sin(phase) + ccv + q[N_MAF_NOISE] * gauss(seed, 1, k))
    out[2] = p_amb_read
    out[3] = q[N_TAMB] + q[N_TC_SIG] * gauss(seed, 3, k)
    # gauge transducer reading (true p - true ambient + noise) + the ambient sensor's reading
    p1 = L.R_AIR * x[nc + c1] / cells[c1, L.C_V]
    out[4] = p1 - p_amb + q[N_P1_SIG] * gauss(seed, 4, k) + p_amb_read + _drift(q, seed, 4, t) * q[N_P1_SPAN_RATIO]
    out[5] = x[os_ + L.S_TC1] + q[N_TC_SIG] * gauss(seed, 5, k)
    p2 = L.R_AIR * x[nc + ip2] / cells[ip2, L.C_V]
    out[6] = p2 - p_amb + q[N_P_SIG] * gauss(seed, 6, k) + p_amb_read + _drift(q, seed, 6, t)
    out[7] = x[os_ + L.S_TC2] + q[N_TC_SIG] * gauss(seed, 7, k)
    out[8] = x[os_ + L.S_TCCO] + q[N_TC_SIG] * gauss(seed, 8, k)
    pim_fl = pim * (q[N_RIPPLE] * math.sin(phase) + ccv)
    out[9] = pim - p_amb + pim_fl + q[N_P_SIG] * gauss(seed, 9, k) + p_amb_read + _drift(q, seed, 9, t)
    out[10] = x[os_ + L.S_TCIM] + q[N_TC_SIG] * gauss(seed, 10, k)
    pem = L.R_AIR * x[nc + iem] / cells[iem, L.C_V]
    out[11] = pem - p_amb + q[N_P_SIG] * gauss(seed, 11, k) + p_amb_read + _drift(q, seed, 11, t)
    out[12] = x[os_ + L.S_TCEM] + q[N_TC_SIG] * gauss(seed, 12, k)
    out[13] = x[os_ + L.S_OMEGA] * 30.0 / math.pi + q[N_NTC_SIG] * gauss(seed, 13, k)
    out[14] = x[os_ + L.S_TH]
    out[15] = x[os_ + L.S_WG]
    out[16] = x[os_ + L.S_IVO]
    out[17] = x[os_ + L.S_EVC]
    out[18] = x[os_ + L.S_D_N]
