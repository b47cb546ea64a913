"""Ingest: dyno logs (D3 text, CSV, Parquet, MDF4) -> validated, versioned, content-hashed datasets.

>>> from phevcal.ingest import ingest, load_dataset
>>> res = ingest(["udds.txt"], "camry")        # -> IngestResult(manifest, path, reused, rejected, ...)
>>> ds = load_dataset("camry"); ds.frame(ds.tests[0])
"""

from phevcal.ingest.core import IngestError, IngestResult, ingest
from phevcal.ingest.dataset import Dataset, list_datasets, load_dataset

__all__ = ["ingest", "IngestResult", "IngestError", "Dataset", "load_dataset", "list_datasets"]
