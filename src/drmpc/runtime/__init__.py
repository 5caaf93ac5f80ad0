"""Real-robot runtime: the DR-MPC controller as a tick function and a people tracker."""

from drmpc.runtime.command import Command, ControllerConfig
from drmpc.runtime.controller import Controller
from drmpc.runtime.tracking import PeopleTracker, Track, TrackerConfig

__all__ = ["Command", "Controller", "ControllerConfig", "PeopleTracker", "Track", "TrackerConfig"]
