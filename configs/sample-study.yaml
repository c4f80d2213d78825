# The committed sample study: three synthetic subjects in ../data-samples/subjects, written by
#   kneepipe synth --subjects 3 --seed 2019 data-samples
# (see data-samples/README.md). Relative paths resolve against this file's folder.
# Ground truth is in data-samples/subjects/<id>/truth/ and data-samples/truth/: no stage reads it.
study: sample
subjects:
  root: ../data-samples/subjects
  side: right
output: ../out/sample
imaging:
  frontal:
    projection: eos
    source_isocentre_mm: 987.0
    source_detector_mm: 1300.0
    pixel_mm: 0.179
  lateral:
    projection: eos
    source_isocentre_mm: 918.0
    source_detector_mm: 1300.0
    pixel_mm: 0.179
poses:
  EOS_0: {role: calibration, nominal_flexion_deg: 0.0}
  EOS_20: {role: evaluation, nominal_flexion_deg: 20.0}
  EOS_45: {role: evaluation, nominal_flexion_deg: 45.0}
  EOS_60: {role: evaluation, nominal_flexion_deg: 60.0}
  EOS_90: {role: calibration, nominal_flexion_deg: 90.0}
