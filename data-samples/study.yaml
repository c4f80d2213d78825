# Synthetic kneepipe cohort written by kneepipe.synth.generate_cohort.
# Ground truth lives in subjects/<id>/truth/ and truth/: no stage reads it.
study: synth-seed2019
subjects:
  root: subjects
  side: right
output: output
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
