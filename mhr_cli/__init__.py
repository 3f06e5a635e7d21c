"""mhr: load the MHR body model and turn its parameters into assets.

    from mhr_cli import load_model
    model = load_model(lod=1)            # embedded default, or load_model("path/to/assets", lod=1)
    posed = model.evaluate(identity, pose, expression)
"""
from mhr_cli.errors import InvalidAsset, InvalidOutput, InvalidParameters, MhrError
from mhr_cli.model import LodMesh, Model, MhrWarning, Posed, Skeleton, load_model
from mhr_cli.params import Params, load_params

__all__ = ["load_model", "load_params", "Model", "Posed", "Params", "Skeleton", "LodMesh", "MhrError",
           "InvalidAsset", "InvalidParameters", "InvalidOutput", "MhrWarning"]
__version__ = "0.1.0"
