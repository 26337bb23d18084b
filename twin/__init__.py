"""BoltTwin's digital twin: bolt model, FMUs, co-simulation and the Gymnasium env.

Importing ``twin`` registers ``BoltPosture-v1`` with Gymnasium (no FMU is loaded until an
environment is made).
"""

from twin.env import register

register()
