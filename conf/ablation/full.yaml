# The full RNNPose (paper Tab. 4, first row): nothing switched off.
