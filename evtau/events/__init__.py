"""Events: the data model, and (later) file and camera sources."""

from evtau.events.dtype import EVENT_DTYPE as EVENT_DTYPE
from evtau.events.dtype import empty_events as empty_events
from evtau.events.dtype import make_events as make_events
