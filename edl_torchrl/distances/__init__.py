"""Wall-aware distances between states, built from explored data (the whole-maze variant of EDL).

A :class:`StateDistance` is any object with ``pairwise(a, b) -> [*B]`` (the distance between two batches of
states) and ``to_goal(states, goal_id) -> [*B]`` (the distance to one of the layout's goals). Euclidean
distance is one (:class:`EuclideanDistance`); :class:`ExploredGraphDistance` is the shortest path through a
graph over explored states whose edges are single unobstructed env steps, so it goes around walls without
ever reading the maze's wall table; :class:`TemporalDistance` is ``||phi(a) - phi(b)||`` with phi trained on
explored transitions under METRA's step constraint (the general form: no graph). Rewards
(``EDLSiblingRivalryReward(state_distance=...)``, :class:`~edl_torchrl.rewards.PotentialShaping`) and Sibling
Rivalry's inclusion rule take one.
"""
from edl_torchrl.distances.base import EuclideanDistance, StateDistance
from edl_torchrl.distances.graph import DisconnectedGoalError, ExploredGraphDistance, farthest_point_sample
from edl_torchrl.distances.temporal import TemporalDistance, TemporalDistanceConfig

__all__ = ["DisconnectedGoalError", "EuclideanDistance", "ExploredGraphDistance", "StateDistance",
           "TemporalDistance", "TemporalDistanceConfig", "farthest_point_sample"]
