# No logger (images still go to <run dir>/images).
