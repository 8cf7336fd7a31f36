# L = w_ma L_ma + w_corr L_corr + w_desc L_desc (paper Sec. 3.3: 1 / 0.5 / 1), the defaults of
# RNNPoseLoss and DescriptorSampling (losses.py), read by ${default:}.
_target_: rnnpose.losses.RNNPoseLoss
w_ma: ${default:}
w_corr: ${default:}
w_desc: ${default:}
symmetric_aware: ${default:}
corr_shown_only: ${default:}       # L_corr only where the observed image shows the target (off: the hidden ones too, as the paper's code)
pos_radius: ${default:}            # descriptor positives / negatives, fractions of the diameter
safe_radius: ${default:}
num_samples: ${default:}           # foreground anchors per crop
num_bg_samples: ${default:}
paired: ${default:}                # score the anchors against their matched model points (the paper's code)
