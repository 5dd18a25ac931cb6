"""Torch networks and their training loop, written for 2 CPU cores first.

No torchvision (it cannot be imported beside this machine's CPU torch) and no downloaded
weights: the backbone, the detection head, NMS and the box coding are written here in plain
torch; kornia does the image geometry of the augmentation. Everything is seeded; on CPU the
same config gives the same weights.

- ``backbone``: a small residual backbone with a top-down feature pyramid down to stride 4.
- ``centernet``: the anchor-free box head (CenterNet-style), its target building, box
  encoding / decoding and losses (penalty-reduced focal loss, L1 on offsets and log sizes).
- ``nms``: per-class batched NMS in torch (agrees with ``workbench.boxes.nms_2d``).
- ``augment``: photometric jitter and a random flip / scale / crop applied to images and
  boxes with one affine matrix.
- ``train``: the detector training loop on in-memory images and box tables.
"""
