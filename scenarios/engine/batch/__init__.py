"""The batched closed loop: many patients stepped together, equal to the per-run engine.

:func:`scenarios.engine.closed_loop.simulate` (the per-run engine) stays the reference and the ROS
nodes keep using it. This package steps a chunk of patients of one scenario and one law at once:
numba-compiled loops over the patient axis that mirror the per-run code operation by operation
(the same floating-point operations in the same order, so the series are bit-identical; the
equivalence tests hold them to the reference), and a Python loop over the control periods.

- :mod:`~scenarios.engine.batch.patient_kernel`: the patient (plant (22) over its delayed pump
  history, laws (24a-c), measurement noise), mirroring :mod:`map_patient_node.patient` and
  :mod:`map_patient_node.plant`;
- :mod:`~scenarios.engine.batch.supervisor_kernel`: the safety supervisor's decisions and the law
  runner's pump limits, mirroring :mod:`lpv_controller_node.safety` and
  :mod:`lpv_controller_node.law`;
- :mod:`~scenarios.engine.batch.law_kernel`: the batched-law protocol (what a law offers to be
  stepped over a patient axis) and the registry of the built-in laws' kernels
  (:mod:`scenarios.engine.batch.laws`);
- :mod:`~scenarios.engine.batch.loop`: :func:`~scenarios.engine.batch.loop.simulate_batch`, one
  step per period in the order of docs/architecture.md ("One step").
"""
