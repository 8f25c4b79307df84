"""Physics of the Harpoon-shift powertrain: parameters, models, compiled integrator, metrics."""

from sim.params import ParameterError, Params, load_params
from sim.result import Result, ShiftMetrics
from sim.scenario import Scenario
from sim.simulate import Plant, PlantOutputs, SimulationError, simulate

__all__ = [
    "ParameterError",
    "Params",
    "Plant",
    "PlantOutputs",
    "Result",
    "Scenario",
    "ShiftMetrics",
    "SimulationError",
    "load_params",
    "simulate",
]
