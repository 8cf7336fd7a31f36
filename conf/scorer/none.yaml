# No scorer: every refined pose is returned as the refiner gives it.
