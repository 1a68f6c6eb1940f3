"""Index layout of the flat float64 arrays that carry controller parameters and state.

The compiled kernel cannot take Python objects, so every controller is described by one
parameter vector (``CP_*``) and one state vector (``CS_*``); the sliding-DFT estimator has its
own state vector (``ES_*``) and ring buffer. The typed Python classes in this package build
and read these arrays; nothing else should index them by number.
"""

from __future__ import annotations

# Controller kinds (CP_KIND).
KIND_OFF = 0  # coil off (u = 0): after a stop or a trip
KIND_OPEN_LOOP = 1
KIND_PI = 2
KIND_PR = 3
KIND_DAC = 4

# Window of the one-period STFT (CP_WINDOW).
WINDOW_RECT = 0
WINDOW_HAMMING = 1

# Parameter vector.
CP_KIND = 0
CP_FREQ_HZ = 1  # drive / reference frequency f_r, Hz
CP_AMP_M = 2  # target amplitude a_r, m
CP_RAMP_S = 3  # soft ramp of the target amplitude from 0, s (0 = step)
CP_KP = 4
CP_KI = 5
CP_KPB = 6
CP_KIB = 7
CP_V_OPEN = 8  # open-loop voltage amplitude, V
CP_VBUS = 9  # bus voltage, V (output and anti-windup limit)
CP_WINDOW = 10
CP_NWIN = 11  # whole samples per period, floor(1 / (f T))
CP_FRAC = 12  # fractional part of samples per period
CP_T = 13  # control period, s
CP_OMEGA0 = 14  # PR resonance, rad/s
CP_PR_WD = 15  # PR pre-warped discrete resonance coefficient, rad/s
CP_ANTIWINDUP = 16  # 1 = clamp integrators at the bus, 0 = plain integrators
CP_T0 = 17  # time at which the test (ramp, reference phase) started, s
CP_COS_WT0 = 18  # cos(w t0), so the reference phase starts at the test start
CP_SIN_WT0 = 19
CP_COS_WT = 20  # cos(w T): the drive phase's rotation per sample
CP_SIN_WT = 21
CP_SIZE = 22

# Controller state vector.
CS_I1 = 0  # PI position integrator / DAC amplitude integrator
CS_I2 = 1  # DAC offset integrator
CS_R1 = 2  # PR resonator state 1
CS_R2 = 3  # PR resonator state 2
CS_U = 4  # last commanded voltage, V
CS_EA = 5  # last amplitude error (DAC) or position error (PI/PR), m
CS_PHASE_K1 = 6  # 1 + the sample index of CS_COS / CS_SIN (0: none yet)
CS_COS = 7  # cos(w t) of that sample
CS_SIN = 8
CS_SIZE = 9

# Estimator state vector: running sums over the newest NWIN samples (rectangular).
ES_R0 = 0
ES_R1RE = 1
ES_R1IM = 2
ES_R2RE = 3
ES_R2IM = 4
ES_AMP = 5  # last amplitude estimate, m
ES_DC = 6  # last DC estimate, m
ES_SIZE = 7

# Ring buffer rows: the products x e^{-j k w t} for k = 0, 1, 2.
EB_P0 = 0
EB_P1RE = 1
EB_P1IM = 2
EB_P2RE = 3
EB_P2IM = 4
EB_ROWS = 5
