"""Simulated flight: scene patterns, the event camera simulator and a PX4-like quadrotor.

``Simulation(load_config())`` flies the configured scene (``[sim]`` in config/default.toml);
see :mod:`evtau.sim.simulation`.
"""

from evtau.sim.event_camera import EventCamera as EventCamera
from evtau.sim.params import SimConfig as SimConfig
from evtau.sim.patterns import Pattern as Pattern
from evtau.sim.patterns import available_patterns as available_patterns
from evtau.sim.patterns import load_pattern as load_pattern
from evtau.sim.render import Renderer as Renderer
from evtau.sim.simulation import IMU_DTYPE as IMU_DTYPE
from evtau.sim.simulation import ApsFrame as ApsFrame
from evtau.sim.simulation import LineTruth as LineTruth
from evtau.sim.simulation import SimPacket as SimPacket
from evtau.sim.simulation import Simulation as Simulation
from evtau.sim.vehicle import Quadrotor as Quadrotor
from evtau.sim.vehicle import VehicleState as VehicleState
from evtau.sim.vehicle import VelocityBodyYawspeed as VelocityBodyYawspeed
