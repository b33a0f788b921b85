"""Physics and algorithms of cylinder power balancing (no FMI).

See docs/architecture.md for the conventions shared by every module.
"""
