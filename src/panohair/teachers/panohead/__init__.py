"""PanoHead teacher: a pure-PyTorch PanoHead generator and safe loading of official checkpoints.

Licence: PanoHead (CC BY-NC-SA 4.0) and the EG3D code it derives from (NVIDIA Source Code
License, non-commercial) restrict their code and weights to non-commercial use. This package
contains none of their code: it is written from the facts in ``reference/panohead.md``. Users
bring the official checkpoint; it is read by a restricted unpickler that never executes the
source embedded in the file (:mod:`.convert`), and is then used under its own licence terms.

Modules: :mod:`.ops` (StyleGAN2 operators), :mod:`.networks` (mapping, synthesis, ToRGB),
:mod:`.decoder` (OSGDecoder), :mod:`.renderer` (rays, importance renderer, marcher),
:mod:`.superres` (8× SR), :mod:`.generator` (``PanoHeadGenerator``), :mod:`.convert`
(checkpoint conversion and loading), :mod:`.teacher` (``PanoHeadTeacher``).
"""
