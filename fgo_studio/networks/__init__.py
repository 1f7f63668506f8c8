"""Networks: the DP3 observation encoder and the FiLM-conditioned 1-D U-Net."""

from fgo_studio.networks.conditional_unet1d import ConditionalUnet1D
from fgo_studio.networks.dp3_encoder import DP3Encoder
from fgo_studio.networks.embeddings import ScalarEncoder, SinusoidalPosEmb

__all__ = ["ConditionalUnet1D", "DP3Encoder", "ScalarEncoder", "SinusoidalPosEmb"]
