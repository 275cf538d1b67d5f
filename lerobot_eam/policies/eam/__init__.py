"""The EAM policy: ``configuration_eam`` (EAMConfig), ``modeling_eam`` (EAMPolicy), ``processor_eam``."""

from .configuration_eam import EAMConfig

__all__ = ["EAMConfig"]
