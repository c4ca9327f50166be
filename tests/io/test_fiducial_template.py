"""The template shipped in the package is the bundled ICT sample's face region, unchanged."""

from __future__ import annotations

import numpy as np

from mimika.io import load_fiducial_template
from mimika.io.fiducials import PACKAGED_TEMPLATE


def test_packaged_template_matches_the_sample(ict_dir):
    assert PACKAGED_TEMPLATE.is_file()
    packaged = load_fiducial_template()
    sample = load_fiducial_template(ict_dir)
    assert packaged.names == sample.names
    np.testing.assert_array_equal(packaged.points, sample.points)
    np.testing.assert_array_equal(packaged.vertices, sample.vertices)
    np.testing.assert_array_equal(np.sort(packaged.faces, axis=0), np.sort(sample.faces, axis=0))
