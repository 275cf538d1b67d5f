"""Demonstration generation: ``python -m datasets_gen --help``."""

from datasets_gen.generate import GenerationConfig, GenerationError, generate

__all__ = ["GenerationConfig", "GenerationError", "generate"]
