"""lvuq.lv: the LV forward model - idealised geometry, users' meshes, QoIs (the catalogue), parameters -> QoIs.

The names are loaded on first use (PEP 562): a study's driver that reads the Model A inputs does
not import the forward map and its solvers.
"""

from __future__ import annotations

from lvuq.lazy import lazy_names

__all__ = ["CATALOGUE", "DEFAULT_QOIS", "LV_INPUTS", "LV_QOIS", "MODEL_A", "ForwardResult", "LVForwardMap", "LVFrame",
           "LVGeometry", "LVMesh", "QoIInfo", "catalogue_table", "check_lv_mesh", "load_lv_mesh", "lv_qois",
           "model_a_means"]

#: public name -> the module of this package that defines it
_HOME = {
    "CATALOGUE": "catalogue",
    "DEFAULT_QOIS": "catalogue",
    "QoIInfo": "catalogue",
    "catalogue_table": "catalogue",
    "LVFrame": "frame",
    "LVMesh": "frame",
    "load_lv_mesh": "frame",
    "LV_INPUTS": "model",
    "LV_QOIS": "model",
    "MODEL_A": "model",
    "ForwardResult": "model",
    "LVForwardMap": "model",
    "check_lv_mesh": "model",
    "model_a_means": "model",
    "LVGeometry": "qoi",
    "lv_qois": "qoi",
}

__getattr__, __dir__ = lazy_names(__name__, _HOME, __all__)
