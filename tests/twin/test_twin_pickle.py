import pickle

import numpy as np
import pytest

from forcectl.twin import temporal_bone_phantom


def test_anatomy_survives_pickling_with_read_only_metadata():
    a = temporal_bone_phantom(seed=3)
    b = pickle.loads(pickle.dumps(a))
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.affine, b.affine)
    assert b.structures == a.structures and dict(b.label_values) == dict(a.label_values)
    assert set(b.metadata) == set(a.metadata)
    with pytest.raises(TypeError):
        b.metadata["seed"] = 1  # type: ignore[index]
