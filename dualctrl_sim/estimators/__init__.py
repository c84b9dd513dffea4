"""The estimators of the hyperstate (docs/estimators.md): what they share and their
interface (``base``), the sigma-point kernels (``sigma_points``), one module per estimator
(``ukf``, ``iukf``, ``ekf`` with its ``jacobians``, ``pf``) and the factory that builds the
scenario's (``factory``). Nothing is imported here: ``scenario`` imports ``base`` and
``ukf``, and the factory imports ``scenario``.
"""
