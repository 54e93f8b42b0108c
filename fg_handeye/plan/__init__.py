r"""Planning the capture: which flange poses to command, and the accuracy they will give.

From what a user knows before calibrating (the request of ``shared/spec/plan-v1.md``: rough
intrinsics, a lens, a rough hand-eye guess, a start pose with the point's pixel and distance
there, the workspace, a margin, the noise), :func:`plan` chooses the stations and predicts their
accuracy.  One module per job, dependencies pointing down:

``request``     the request: read, validated, written (:class:`PlanRequest`, :class:`Workspace`)
``model``       the guess (:class:`Guess`) and ``calibrate``'s camera model and priors for a
                dataset (:func:`camera_setup`); pixels and rays through the lens
``view``        does a pose keep the point in view, robustly to a rough guess (:func:`check_view`)
``pool``        the candidate stations (:func:`candidate_pool`)
``design``      their information in the factor graph, the selection and the refinement
                (:func:`station_information`, :func:`select`, :func:`refine_stations`)
``prediction``  the covariance of a capture at the guess (:func:`predict_capture`, ``predict``)
``route``       the order of the stations (:func:`order_path`)
``output``      the plan, its prediction and its CSV, written (:class:`Plan`, :func:`write_plan`)
``planner``     :func:`plan` and :func:`plan_additions` (``plan --add``: the second phase of the
                two-phase capture, its view from the first result's error bars)
``scenes``      simulated requests and truths for the tests and the benchmark

The steps of :func:`plan`:

1. the guessed point: the start pixel back-projected (through the lens) to the start distance;
2. a candidate pool: pure translations at the start orientation (the closed form's reference)
   and rotations within the tilt, each placing the point at a pixel and distance; a candidate is
   kept where the flange is in the box and the point is in front, inside the image by the margin
   (and within the lens' monotonic radius) *robustly*: for every truth with the hand-eye off by
   :data:`ROUGH_ROTATION_RAD` / :data:`ROUGH_TRANSLATION_M`, a focal length off by
   :data:`ROUGH_FOCAL` and a start distance off by :data:`ROUGH_DISTANCE`, or, where the request
   states ``guess_sigma``, with high probability under that error (the ellipsoid of
   :data:`VIEW_Z` sigmas: :func:`request_roughness`);
3. selection: the per-station information of the factor graph ``calibrate`` builds for the
   plan's dataset (its camera model, the lens held fixed or estimated from its prior; pixel
   noise, robot noise marginalised into it, the camera's prior), linearised at the guess;
   greedy, then a Fedorov exchange, minimising a criterion of the marginal hand-eye covariance
   (:data:`CRITERIA`: by default the larger of the rotation's and the translation's variance,
   each relative to a typical capture from the pool), while keeping what the closed form
   needs (:data:`MIN_PLAN_TRANSLATIONS` translations, :data:`MIN_PLAN_ROTATIONS` rotations);
   then each chosen station moved in the continuous workspace where that lowers the criterion;
4. the order: nearest neighbour from the start, then 2-opt;
5. the prediction: ``graph.covariance_at`` of the planned capture at the guess, in the same
   camera model: the Cramer-Rao bound if the guess were the truth.
"""

from __future__ import annotations

from .design import (MAX_EXCHANGE_PASSES, REFINE_PASSES, REFINE_SHRINK, REFINE_STEPS, REFINE_TRIES, balanced_weights,
                     criterion_weights, gains, rank2_update, refine_stations, regulariser, select, station_information)
from .model import (LENS_RADIUS_FRACTION, CameraSetup, Guess, camera_setup, guess_lens, guess_point, pixels,
                    radius_limit, ray_directions)
from .output import Plan, csv_text, prediction_path, summary_lines, write_plan
from .planner import (CRITERIA, FREE_SIGMA_PX, guess_roughness, plan, plan_additions, plan_camera, plan_model,
                      request_guess, request_pool, request_roughness, result_roughness)
from .pool import (DISTANCE_RANGE, MAX_DRAWS_FACTOR, MIN_TILT_RAD, POOL_ROTATIONS, POOL_TRANSLATIONS, Pool,
                   candidate_pool, feasible, look, tilt_rad)
from .prediction import (PREDICTION_VERSION, PlanLayout, Prediction, guess_for, layout, predict_capture, predict_file,
                         read_hand_eye_guess, triangulate_point)
from .request import (DEFAULT_GUESS_SIGMA_FOCAL_PERCENT, DEFAULT_GUESS_SIGMA_ROTATION_DEG,
                      DEFAULT_GUESS_SIGMA_TRANSLATION_MM, MAX_GUESS_SIGMA, GuessSigma, MIN_PLAN_ROTATIONS, MIN_PLAN_STATIONS, MIN_PLAN_TRANSLATIONS, REQUEST_VERSION, PlanRequest,
                      Workspace, load_request, parse_request, read_pose, request_to_document)
from .route import PATH_M_PER_RAD, order_path, path_length, pose_distance
from .scenes import (HIDDEN_BOX_M, HIDDEN_GUESS_SIGMA, HIDDEN_MARGIN_PX, HIDDEN_TILT_DEG, drawn_truth,
                     hidden_like_request, observe_plan, perturbed_truth, random_request)
from .view import (GUESS_SIGMA_DISTANCE, VIEW_Z, FAR_SIDE, MIN_DEPTH_FRACTION, ROUGH_DISTANCE, ROUGH_FOCAL, ROUGH_ROTATION_RAD, ROUGH_TRANSLATION_M,
                   SIDES, WORST_CASE_ITERATIONS, WORST_CASE_PAD, Roughness, check_view, first_order, perturbed_scenes,
                   worst_case)

__all__ = ["DEFAULT_GUESS_SIGMA_FOCAL_PERCENT", "DEFAULT_GUESS_SIGMA_ROTATION_DEG", "DEFAULT_GUESS_SIGMA_TRANSLATION_MM",
           "GUESS_SIGMA_DISTANCE", "guess_roughness", "GuessSigma", "MAX_GUESS_SIGMA", "request_roughness",
           "result_roughness", "VIEW_Z", "HIDDEN_BOX_M", "HIDDEN_GUESS_SIGMA", "HIDDEN_MARGIN_PX", "HIDDEN_TILT_DEG",
           "drawn_truth", "hidden_like_request", "balanced_weights", "camera_setup", "CameraSetup", "candidate_pool", "check_view", "CRITERIA",
           "criterion_weights", "csv_text",
           "DISTANCE_RANGE", "FAR_SIDE", "feasible", "first_order", "FREE_SIGMA_PX", "gains", "Guess", "guess_for",
           "guess_lens", "guess_point", "layout", "LENS_RADIUS_FRACTION", "load_request", "look", "MAX_DRAWS_FACTOR",
           "MAX_EXCHANGE_PASSES", "MIN_DEPTH_FRACTION", "MIN_PLAN_ROTATIONS", "MIN_PLAN_STATIONS",
           "MIN_PLAN_TRANSLATIONS", "MIN_TILT_RAD", "observe_plan", "order_path", "parse_request", "path_length",
           "PATH_M_PER_RAD", "perturbed_scenes", "perturbed_truth", "pixels", "Plan", "plan", "plan_additions",
           "plan_camera", "plan_model", "PlanLayout", "PlanRequest", "Pool", "POOL_ROTATIONS", "POOL_TRANSLATIONS",
           "pose_distance", "predict_capture", "predict_file", "Prediction", "prediction_path", "PREDICTION_VERSION",
           "radius_limit", "random_request", "rank2_update", "ray_directions", "read_hand_eye_guess", "read_pose",
           "REFINE_PASSES", "REFINE_SHRINK", "refine_stations", "REFINE_STEPS", "REFINE_TRIES", "regulariser",
           "request_guess", "request_pool", "request_to_document", "REQUEST_VERSION", "ROUGH_DISTANCE",
           "ROUGH_FOCAL", "ROUGH_ROTATION_RAD", "ROUGH_TRANSLATION_M", "Roughness", "select", "SIDES",
           "station_information", "tilt_rad", "triangulate_point", "Workspace", "worst_case",
           "WORST_CASE_ITERATIONS", "WORST_CASE_PAD", "summary_lines", "write_plan"]
