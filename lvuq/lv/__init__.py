"""lvuq.lv: the LV forward model - idealised geometry, users' meshes, QoIs, parameters -> QoIs."""

from lvuq.lv.frame import LVFrame, LVMesh, load_lv_mesh
from lvuq.lv.model import (LV_INPUTS, LV_QOIS, MODEL_A, ForwardResult, LVForwardMap, check_lv_mesh,
                           model_a_means)
from lvuq.lv.qoi import LVGeometry, lv_qois

__all__ = ["LV_INPUTS", "LV_QOIS", "MODEL_A", "ForwardResult", "LVForwardMap", "LVFrame", "LVGeometry", "LVMesh",
           "check_lv_mesh", "load_lv_mesh", "lv_qois", "model_a_means"]
