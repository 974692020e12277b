"""lvuq.lv: the LV forward model - idealised geometry, QoIs, parameters -> QoIs."""

from lvuq.lv.model import LV_INPUTS, LV_QOIS, MODEL_A, ForwardResult, LVForwardMap, model_a_means
from lvuq.lv.qoi import LVGeometry, lv_qois

__all__ = ["LV_INPUTS", "LV_QOIS", "MODEL_A", "ForwardResult", "LVForwardMap", "LVGeometry", "lv_qois",
           "model_a_means"]
