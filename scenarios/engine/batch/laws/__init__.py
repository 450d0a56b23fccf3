"""The built-in laws' batched forms: one module per law, each a compiled kernel that mirrors the
per-patient law operation by operation (registered in
:data:`scenarios.engine.batch.law_kernel.BUILTIN_BATCHED`).

Each class is built as ``Class(law, n_patients)`` from the per-patient law instance (so its
settings have one source, the law's constructor) and implements the batched-law protocol of
:mod:`scenarios.engine.batch.law_kernel`: ``reset()``, ``step(inp, active, out)``,
``resync(rate, inp, mask)`` and the ``x_e_mmhg_s`` array. The kernels take the input and output
arrays (``BatchLawInput.values``, ``BatchLawOutput.values``) and loop over the patients.
"""
