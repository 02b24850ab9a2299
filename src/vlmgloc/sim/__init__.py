"""Procedural grocery and lab worlds, sensors, trajectories and a simulated VLM that write datasets
in the public dataset contract (``docs/simulator.md``)."""

from vlmgloc.sim.change import ChangeLog, apply_month_change
from vlmgloc.sim.config import SimConfig, default_sim_config, load_sim_config
from vlmgloc.sim.grocery import make_grocery_world
from vlmgloc.sim.lab import make_lab_world
from vlmgloc.sim.render import render_world
from vlmgloc.sim.simulate import simulate
from vlmgloc.sim.world import World, WorldObject

__all__ = [
    "simulate",
    "make_grocery_world",
    "make_lab_world",
    "render_world",
    "World",
    "WorldObject",
    "SimConfig",
    "default_sim_config",
    "load_sim_config",
    "apply_month_change",
    "ChangeLog",
]
