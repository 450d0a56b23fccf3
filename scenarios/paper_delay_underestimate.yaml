# Paper case 3 (Fig. 6): the transport delay is under-estimated by 50 %.
# Modelled as: the patient's true delay is twice the tau-law output (still saturated at 70 s),
# and the scheduling estimate sent to the controller is half the true delay. The PI is tuned
# (SIMC) for the nominal 35 s delay.
schema_version: 1
name: paper_delay_underestimate
description: >
  Reference tracking as in paper_tracking while the true delay is twice the nominal law
  (saturated at 70 s) and the controller is told half of it (delay under-estimated by 50 %).
duration_s: 3600
control_period_s: 1.0
seed: 3
patient:
  kind: fixed
  delay_scale: 2.0
reference:
  - {t_s: 0, map_mmhg: 70}
  - {t_s: 120, map_mmhg: 80}
  - {t_s: 1500, map_mmhg: 90}
  - {t_s: 2700, map_mmhg: 85}
oracle_error:         # the controller is told half the true delay (scheduling.source: oracle)
  tau_scale: 0.5
controllers: [lpv, pi]
