"""Geometry: PH-curve paths and the obstacle world."""

from missionopt.geometry.ph import PHBatch as PHBatch
from missionopt.geometry.ph import PHPath as PHPath
from missionopt.geometry.ph import PHQuintic as PHQuintic
from missionopt.geometry.ph import hermite as hermite
from missionopt.geometry.ph import hermite_all as hermite_all
from missionopt.geometry.ph import hermite_batch as hermite_batch
from missionopt.geometry.world import NoPathError as NoPathError
from missionopt.geometry.world import World as World
from missionopt.geometry.world import sample_path as sample_path
