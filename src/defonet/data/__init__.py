"""defonet.data: the dataset format, condition encoders, and the Lightning data module."""

from defonet.data.dataset import ConditionField, Dataset, Sample, open_dataset, write_dataset

__all__ = ["ConditionField", "Dataset", "Sample", "open_dataset", "write_dataset"]
