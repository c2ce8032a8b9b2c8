"""Scenario files the CLI tests write: one short, valid circle run."""

#: A 2 s circle run at dt = 0.01 under the paper's loop (valid in every field).
SHORT = """
[platform]
mass = 10.0
inertia = 5.0
[reference]
type = "circle"
[controller]
k1 = 2.0
k2 = 2.0
k4 = 10.0
[simulation]
t_final = 2.0
dt = 0.01
"""
