# The knee-model study of companion paper 001 on OpenSim: recumbent pedaling with the contact
# (Yamaguchi-Zajac / Delp), four-bar and pin knees (docs/pedal.md):
#   kneepipe pedal configs/pedal-gait2392.yaml
# The model is the OpenSim generic gait2392 in ../shared/opensim-models (not part of this repo;
# OpenSim project, CC BY: Delp et al. 1990). Relative paths resolve against this folder.
pedal:
  model: ../../shared/opensim-models/models/gait2392_thelen2003muscle.osim
  output: ../build/pedal-gait2392
  knees: [contact, fourbar, pin]
  power_w: 250              # the paper's data: 250 W at 90 rpm
  cadence_rpm: 90
  crank_from_hip_m: [0.72, 0.0]   # not given by the paper (docs/pedal.md)
  pelvis_recline_deg: 35
  crank_length_m: 0.170
  mesh_interval_s: 0.02
