"""Batches of one image size: frames of many cameras, each seen whole at its own aspect.

A batch is one tensor, so every image in it must have the same ``(H, W)``. When the network
input follows each camera's aspect (``data.pixel_budget``), :class:`SizeBucketBatchSampler` reads
the order of an ordinary sampler (shuffled or sequential, or Lightning's distributed sampler under
DDP) and fills one batch per size as the indices arrive: a batch is emitted when it is full, the
part-filled ones at the end (unless ``drop_last``). Every index is used once per epoch, and the
shuffle's randomness is the sampler's own.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence

from torch.utils.data import BatchSampler, Sampler


class SizeBucketBatchSampler(BatchSampler):
    """Group the indices of ``sampler`` into batches of equal image size.

    Args:
        sampler: the order of the indices (e.g. ``RandomSampler`` or ``SequentialSampler``).
        batch_size: indices per batch.
        drop_last: drop the part-filled batch of each size at the end of an epoch.
        sizes: ``sizes[i]`` is the network input ``(H, W)`` of index ``i`` (any hashable key works).
    """

    def __init__(
        self,
        sampler: Sampler[int] | Iterable[int],
        batch_size: int,
        drop_last: bool,
        sizes: Sequence[tuple[int, int]] = (),
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        super().__init__(sampler, batch_size, drop_last)
        self.sizes = list(sizes)

    def __iter__(self) -> Iterator[list[int]]:
        pending: dict[tuple[int, int], list[int]] = {}
        for index in self.sampler:
            key = self.sizes[index]
            bucket = pending.setdefault(key, [])
            bucket.append(index)
            if len(bucket) == self.batch_size:
                yield bucket
                pending[key] = []
        if not self.drop_last:
            for bucket in pending.values():
                if bucket:
                    yield bucket

    def __len__(self) -> int:
        # a sampler over the whole data set (shuffled or not) holds every index once: count the sizes
        # without iterating it, which would draw from a random sampler's generator
        indices = range(len(self.sizes)) if len(self.sampler) == len(self.sizes) else self.sampler
        counts: dict[tuple[int, int], int] = {}
        for index in indices:
            counts[self.sizes[index]] = counts.get(self.sizes[index], 0) + 1
        if self.drop_last:
            return sum(n // self.batch_size for n in counts.values())
        return sum(-(-n // self.batch_size) for n in counts.values())
