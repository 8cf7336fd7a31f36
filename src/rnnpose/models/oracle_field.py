"""The oracle field estimator: the ground-truth field (Eq. 1 under the true pose) in place of the
network. With the same crops, rendering cycles and solver it is the loop's ceiling, and the
check that the geometry and the solver are exact."""

from __future__ import annotations

from rnnpose.geometry import Pose
from rnnpose.geometry.fields import ground_truth_flow
from rnnpose.objects.batch import ObjectBatch

from .field import Field, FieldEstimator, FixedField, ReferenceView
from .record import recorded


@recorded
class OracleField(FieldEstimator):
    """`pi(T_gt T_ref^-1 X_ref) - x` on the rendered foreground, every pixel weighted equally."""

    uses_ground_truth = True

    def begin(self, view: ReferenceView, objects: ObjectBatch, features, T_target: Pose | None) -> FixedField:
        if T_target is None:
            raise ValueError("the oracle field estimator needs the true pose (T_gt)")
        flow, _ = ground_truth_flow(view.render_depth, view.camera, view.T_ref, T_target)
        return FixedField(Field.of(view, flow))
