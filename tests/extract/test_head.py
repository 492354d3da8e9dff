"""Head extraction's per-vertex attributes."""

import numpy as np
import torch

from panohair.extract.grid import GridSpec
from panohair.extract.head import extract_head, vertex_attributes
from panohair.extract.mesh import vertex_normals
from panohair.student.model import Student, StudentConfig


def test_a_tangent_plane_students_vertex_orientations_are_tangent_to_the_mesh():
    """With tangent_orientation the mesh's own normals set the plane (no autograd pass); the
    free head's orientations at the same vertices are not tangent, so the test can fail."""
    torch.manual_seed(0)
    free = Student(StudentConfig(hidden=16))
    tangent = Student(StudentConfig(hidden=16, tangent_orientation=True))
    tangent.load_state_dict(free.state_dict())
    trigrid = torch.randn(1, 3, 32, 3, 16, 16)
    spec = GridSpec(48, 0.75)
    head = extract_head(tangent, trigrid, spec)
    n = vertex_normals(head.vertices, head.faces)
    assert len(head.vertices) > 1000
    assert np.abs((head.orientation * n).sum(1)).max() < 1e-4
    _, raw = vertex_attributes(free, trigrid, head.vertices)
    assert np.abs((raw * n).sum(1)).mean() > 0.1
    # the same vertices through autograd's normal (∇s of the sphere-like SDF) agree closely
    _, by_grad = vertex_attributes(tangent, trigrid, head.vertices, chunk=500)
    assert np.median(np.abs((by_grad * head.orientation).sum(1))) > 0.99
