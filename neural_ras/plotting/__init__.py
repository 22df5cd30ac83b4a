"""Figures. Every function takes ``ax=None`` (a new figure when None) and returns what it drew;
nothing here calls ``plt.show()`` or chooses a matplotlib backend (the command-line tools select
``Agg``; a notebook keeps its own). Modules: ``values`` (value-function level sets over targets and
obstacles), ``ras`` (RAS sets and trajectories), ``neural`` and ``verification`` (neural against grid
level sets and error maps), ``figures`` (:func:`~neural_ras.plotting.figures.save_figure`)."""
