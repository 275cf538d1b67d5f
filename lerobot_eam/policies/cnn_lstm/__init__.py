"""The velocity baseline (thesis ch. 5-6): ``configuration_cnn_lstm`` (CNNLSTMConfig), ``modeling_cnn_lstm``
(CNNLSTMPolicy), ``processor_cnn_lstm``."""

from .configuration_cnn_lstm import CNNLSTMConfig, steps_for_epochs

__all__ = ["CNNLSTMConfig", "steps_for_epochs"]
