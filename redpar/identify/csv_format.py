"""The identification CSV format's fixed vocabulary (JAX- and NumPy-free), shared by the reader
(:mod:`redpar.identify.data`) and the ``redpar identify`` command's help (:mod:`redpar.identify.cli`)."""

from __future__ import annotations

__all__ = ["CSV_COLUMNS"]

#: The CSV header, exactly: t [s], the actuated joint angles theta1..3 [rad], the joint torques tau1..3 [N·m].
CSV_COLUMNS: tuple[str, ...] = ("t", "theta1", "theta2", "theta3", "tau1", "tau2", "tau3")
