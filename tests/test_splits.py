"""The LASA splits: defaults are tuned on lasa/tune only, the headline table is lasa/heldout."""

from dsbench import lasa, registry
from dsbench.runner import expand_datasets


def test_tune_and_heldout_partition_the_30_shapes_and_six_is_tune():
    regs = registry.datasets()
    tune, heldout = list(regs.get("lasa/tune")), list(regs.get("lasa/heldout"))
    everything = list(regs.get("lasa/all"))
    assert len(tune) == 6 and len(heldout) == 24 and len(everything) == 30
    assert not set(tune) & set(heldout) and set(tune) | set(heldout) == set(everything)
    assert list(regs.get("lasa/six")) == tune  # the old name, an alias
    assert tune == [f"lasa/{s}" for s in ("Angle", "CShape", "GShape", "PShape", "Sshape", "Worm")]
    assert heldout == [f"lasa/{s}" for s in lasa.SHAPES if s not in lasa.TUNE]  # in the dataset's own order


def test_a_split_expands_to_the_same_per_shape_jobs_as_lasa_all():
    # the rows of lasa/heldout are those of lasa/all for its shapes: one cache, one store
    assert expand_datasets(["lasa/heldout"]) == [d for d in expand_datasets(["lasa/all"]) if d not in
                                                 expand_datasets(["lasa/tune"])]
    assert expand_datasets(["lasa/six", "lasa/tune"]) == expand_datasets(["lasa/tune"])
