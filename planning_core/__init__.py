"""planning_core package."""
