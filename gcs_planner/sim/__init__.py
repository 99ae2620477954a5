"""Fixed-wing simulation that flies exported MAVLink missions (see model.py and flight.py)."""

from .flight import FlightResult, simulate_dir, simulate_missions
from .model import AutopilotParams, FleetSim

__all__ = ["AutopilotParams", "FleetSim", "FlightResult", "simulate_dir", "simulate_missions"]
