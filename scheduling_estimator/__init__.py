"""The scheduling estimator: online estimates of rho = (K, T, tau) from MAP and the delivered rate.

Its own ROS package because it runs as its own process (``scheduling_estimator_node``, started
only when a scenario schedules on the estimator). ``estimator`` holds
:class:`~scheduling_estimator.estimator.SchedulingEstimator`, the one implementation; ``kernel``
its per-period step compiled with numba (imported only when an estimator is built); ``node`` the
thin rclpy adapter. Its settings, :class:`map_interfaces.estimation.EstimatorConfig`, stay in the
contract because the scenario file, which every process reads, validates their overrides.
"""
