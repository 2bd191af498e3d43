"""Report figures (PNG) like the seed thesis's Figures 5.1-5.12, drawn from a plan document.

Every plan gets Figures 5.1-5.4 (top view with paths and corridors; ‖v‖, ‖a‖ profiles with the
limits and any top-level ``comparison`` trajectories; isometric 3-D view; XY/XZ/YZ views). Plans
with two or more vehicles also get 5.5-5.12; the "before deconfliction" ones (5.9, 5.10) use each
vehicle's optional ``initial_trajectory`` and are skipped when no vehicle has one, in which case
5.11 shows the instant of minimum separation of the final trajectories. Matplotlib is imported
lazily (Agg, no pyplot state). Units: metres, seconds, ENU.
"""

from planning_core.figures.report import write_report

__all__ = ["write_report"]
