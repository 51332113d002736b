"""Stage 2: segmentation — three-view 2D U-Net ensemble, its training, and label-map import.

Modules: `unet` (network), `synth` (domain randomisation), `dataset` (training slices),
`sources` (phantom / label-map training data), `train` (training CLI), `infer` (inference),
`labelmap_import` (existing label maps through a label table), `toy` (tiny test label maps).
Heavy modules (torch) are imported where used, so `labelmap_import` stays light.
"""
