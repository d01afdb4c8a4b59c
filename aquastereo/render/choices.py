"""The renderers' choice lists, declared once (no torch, no Mitsuba: the command line and the run's
config read them before anything heavy is imported)."""

#: How the sun's light at depth falls on a surface: by its orientation (the default) or as on a
#: horizontal plate facing up.
SHADINGS = ("orientation", "flat")

#: Mitsuba's veil: the shared light model's (the default, noise-free) or the sun path traced.
VEILS = ("table", "volumetric")
