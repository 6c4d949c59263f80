# The robot stands in its start posture, the PD actuators holding it.
name: stand
description: iCub standing on both feet, PD position control holding the start posture.
mode: stand
robot: iCubNancy01
duration_s: 10.0
