# OpenCV DIS optical flow between the rendered and the observed crop: the classical baseline.
_target_: rnnpose.models.classical_flow.DISField
preset: medium
