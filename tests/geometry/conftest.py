import torch

# float64 checks are exact to 1e-9, float32 to 1e-5 (relative to the quantity's scale).
TOL = {torch.float64: 1e-9, torch.float32: 1e-5}
