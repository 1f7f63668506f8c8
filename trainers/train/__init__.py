"""Training: the loop, its config, data order, DistributedDataParallel and the torchrun entry."""
