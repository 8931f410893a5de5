"""Camera model, image lines and frames (shared/DESIGN.md "Conventions")."""

from evtau.geometry.camera import Camera as Camera
from evtau.geometry.camera import read_calibration as read_calibration
