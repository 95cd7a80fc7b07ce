from dsbench import lasa
from dsbench.hookspecs import hookimpl


@hookimpl
def register_datasets(register):
    for shape in lasa.SHAPES:
        register(f"lasa/{shape}", lasa.loader(shape))
    # the splits (docs/protocol.md): tune on lasa/tune only, report lasa/heldout; lasa/six is the old name of tune
    register("lasa/tune", [f"lasa/{s}" for s in lasa.TUNE])
    register("lasa/heldout", [f"lasa/{s}" for s in lasa.HELDOUT])
    register("lasa/six", [f"lasa/{s}" for s in lasa.SIX])
    register("lasa/all", [f"lasa/{s}" for s in lasa.SHAPES])
