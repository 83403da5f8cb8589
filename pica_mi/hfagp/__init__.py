"""HFA-GP (Bai et al., CVPR 2023): a personalized avatar from one monocular video on the
project's generative prior (:mod:`pica_mi.prior`).

* :mod:`~pica_mi.hfagp.basis`: the personalized basis ``w = Q alpha + delta`` in W+;
* :mod:`~pica_mi.hfagp.encoders`: the RGB, 3DMM and audio drivers;
* :mod:`~pica_mi.hfagp.datamanager`: a monocular video in the talking-head layout;
* :mod:`~pica_mi.hfagp.method`: the model and the trainer's method (two stages);
* :mod:`~pica_mi.hfagp.run`: the run folder; :mod:`~pica_mi.hfagp.spec`: the registry entry
  (``pica-mi fit monocular``); :mod:`~pica_mi.hfagp.render`: ``pica-mi render RUN``.
"""
