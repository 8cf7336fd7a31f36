# The classical, training-free scorer (rnnpose.scoring.EdgeScorer): how much of the object's
# rendered contour lies on image edges of the same orientation (a truncated, oriented chamfer, in a
# window at a canonical object size). A refined pose is returned only where it scores above the
# initial pose by more than `margin` (chosen on synthetic renders: scripts/scorer_study.py).
_target_: rnnpose.scoring.EdgeScorer
object_size: 160
tolerance: 0.05
margin: 0.0
