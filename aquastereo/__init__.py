"""AquaStereo: physically controlled underwater stereo data, matchers and benchmarks."""

__version__ = "0.1.0"
