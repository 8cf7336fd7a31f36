# L = w_ma L_ma + w_corr L_corr + w_desc L_desc (paper Sec. 3.3: 1 / 0.5 / 1).
_target_: rnnpose.losses.RNNPoseLoss
w_ma: 1.0
w_corr: 0.5
w_desc: 1.0
symmetric_aware: true
pos_radius: 0.05                   # descriptor positives / negatives, fractions of the diameter
safe_radius: 0.1
num_samples: 256                   # foreground anchors per crop
num_bg_samples: 64
paired: true                       # score the anchors against their matched model points (the paper's code)
