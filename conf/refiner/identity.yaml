# The initial pose, unchanged: the floor every refiner must beat.
name: identity
