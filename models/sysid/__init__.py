"""System identification of linear surrogates, one class per method:

    model = HAVOKc(q=50, period=600).fit(data).model     # also ERA, N4SID, DMDc, ARX
    k, y_hat = model.predict(data, steps=50)             # steps-ahead predictions
    k, y_sim = model.free_run(data)                      # simulation from the inputs
    model.save("m.npz"); load_model("m.npz").to_control()
"""
from .arx import ARX
from .data import DataError, IOData, load_csv
from .dmdc import DMDc
from .era import ERA
from .havokc import HAVOKc, HavokcModel
from .metrics import fit_percent, validation_figures
from .model import LatentModel, LinearModel, Window, WindowModel, load_model
from .n4sid import N4SID

METHODS = {"havokc": HAVOKc, "era": ERA, "n4sid": N4SID, "dmdc": DMDc, "arx": ARX}
