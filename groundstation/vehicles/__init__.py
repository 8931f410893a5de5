"""Vehicles: the interface, the simulated quadrotor, the MAVSDK/PX4 link."""

from groundstation.vehicles.base import Vehicle as Vehicle
from groundstation.vehicles.base import VehicleError as VehicleError
from groundstation.vehicles.base import VehicleState as VehicleState
