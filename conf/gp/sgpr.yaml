# Inducing-point GP with the collapsed (Titsias) bound, gpytorch's InducingPointKernel.
defaults:
  - exact
  - _self_
model: sgpr
