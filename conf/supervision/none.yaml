# Residual-only training (the headline setting).
kind: none
