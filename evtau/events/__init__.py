"""Events: the data model, and file and camera sources.

Readers of the optional formats (AEDAT4, ROS bags, live DAVIS) import their decoder package only
when used; :func:`open_source` picks the reader for a path.
"""

from evtau.events.detect import FORMATS as FORMATS
from evtau.events.detect import detect_format as detect_format
from evtau.events.detect import open_source as open_source
from evtau.events.dtype import EVENT_DTYPE as EVENT_DTYPE
from evtau.events.dtype import empty_events as empty_events
from evtau.events.dtype import make_events as make_events
from evtau.events.errors import CameraUnavailable as CameraUnavailable
from evtau.events.errors import EventFileError as EventFileError
from evtau.events.replay import Replay as Replay
from evtau.events.source import IMU_DTYPE as IMU_DTYPE
from evtau.events.source import Calibration as Calibration
from evtau.events.source import EventSource as EventSource
from evtau.events.source import Frame as Frame
from evtau.events.writers import Hdf5Writer as Hdf5Writer
from evtau.events.writers import NpyWriter as NpyWriter
from evtau.events.writers import NpzWriter as NpzWriter
from evtau.events.writers import write_events as write_events
