"""A tiny talking-head video and a tiny untrained prior for HFA-GP's tests."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def tiny_video(tmp_path_factory, ict_dir, variant_name):
    from pica_mi.synth.speech import speak

    try:
        speak("a")
    except ValueError as exc:
        pytest.skip(str(exc))
    from pica_mi.hfagp.spec import tiny_video as make

    return make(tmp_path_factory.mktemp("hfagp_video"))


@pytest.fixture(scope="session")
def tiny_prior_dir(tmp_path_factory):
    from pica_mi.hfagp.spec import tiny_prior

    return tiny_prior(tmp_path_factory.mktemp("hfagp_prior"))
