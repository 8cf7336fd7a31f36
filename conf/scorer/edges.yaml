# The classical, training-free scorer (rnnpose.scoring.EdgeScorer): how much of the object's
# rendered contour lies on image edges of the same orientation (a truncated, oriented chamfer, in a
# window at a canonical object size). A refined pose is returned only where it scores above the
# initial pose by more than `margin`: rnnpose.scoring.edge_scorer.MARGIN, chosen on synthetic
# renders (scripts/scorer_study.py synthetic); the other settings are EdgeScorer's defaults.
_target_: rnnpose.scoring.EdgeScorer
margin: 0.08
