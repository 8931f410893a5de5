"""Intrinsic-tau guidance: tau trajectories, gaps, line IBVS (paper Section IV)."""

from evtau.guidance.gaps import gap_vector as gap_vector
from evtau.guidance.goal import lines_from_segments as lines_from_segments
from evtau.guidance.goal import planes_in_camera as planes_in_camera
from evtau.guidance.ibvs import ServoError as ServoError
from evtau.guidance.ibvs import interaction_matrix as interaction_matrix
from evtau.guidance.servo import ServoCommand as ServoCommand
from evtau.guidance.servo import TauServo as TauServo
from evtau.guidance.tau import CoupledGaps as CoupledGaps
from evtau.guidance.tau import TauProfile as TauProfile
