# Overrides of a grid of the problem (lo, hi, shape; null keeps the problem's own), placed at `grid`
# (the problem's grid) or `candidates` (Algorithm 1's candidate states) by the tools' defaults lists.
lo: null
hi: null
shape: null
