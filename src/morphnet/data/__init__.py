"""Datasets on disk: the HDF5 format (:mod:`morphnet.data.format`) and its readers (the only h5py readers).

Usage::

    from torch.utils.data import DataLoader
    from morphnet.data import MorphDataset, collate, read_arrays

    ds = MorphDataset("mag3.h5", fields=("actuation", "labels/initial"), in_memory=True)
    loader = DataLoader(ds, batch_size=1024, shuffle=True, num_workers=2, collate_fn=collate)
    arrays = read_arrays("mag3.h5", ["actuation", "labels/max"])   # dict of numpy arrays
"""

from morphnet.data.format import DATASET_FORMAT, FORMAT_VERSION, field_specs, input_fields, input_names
from morphnet.data.reader import MorphDataset, collate, read_arrays, read_attrs

__all__ = [
    "DATASET_FORMAT",
    "FORMAT_VERSION",
    "MorphDataset",
    "collate",
    "field_specs",
    "input_fields",
    "input_names",
    "read_arrays",
    "read_attrs",
]
