"""The mvsgeom core: differentiable multi-view geometry on tensors (cameras, planes, sweeps, warps,
cost volumes, reconstruction errors, fusion, metrics). It imports torch, Kornia and einops only,
never ``mvsgeom.io`` or ``mvsgeom.synthetic``; its public names are re-exported as ``mvsgeom.X``."""
