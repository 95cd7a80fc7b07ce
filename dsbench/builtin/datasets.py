from dsbench import lasa
from dsbench.hookspecs import hookimpl


@hookimpl
def register_datasets(register):
    for shape in lasa.SHAPES:
        register(f"lasa/{shape}", lasa.loader(shape))
    register("lasa/six", [f"lasa/{s}" for s in lasa.SIX])
    register("lasa/all", [f"lasa/{s}" for s in lasa.SHAPES])
