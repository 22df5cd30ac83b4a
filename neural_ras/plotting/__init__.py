"""Figures. Every function takes ``ax=None`` (a new figure when None) and returns what it drew;
nothing here calls ``plt.show()``. Modules: ``values`` (value-function level sets over targets and
obstacles), ``ras`` (RAS sets and trajectories), ``neural`` (neural against grid level sets)."""
