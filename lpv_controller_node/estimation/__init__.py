"""Online estimation of the scheduling parameters rho = (K, T, tau) from MAP and pump rate.

``estimator`` holds :class:`~lpv_controller_node.estimation.estimator.SchedulingEstimator`, the
one implementation; ``kernel`` its per-period step compiled with numba (imported only when an
estimator is built). The configuration is :class:`map_interfaces.estimation.EstimatorConfig`.
"""
