"""Face tracking of real videos (``pica-mi track``): MediaPipe's 468-point face mesh, mapped
onto the ICT-FaceKit head, and a least-squares fit of identity, head pose and expression
coefficients per frame. See :mod:`pica_mi.track.tracker` and the README's "Tracking a real
video" section."""
