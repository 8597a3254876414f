"""Rerun recordings of demos, segmenter checks, policy rollouts and replays, and their layouts.

One ``.rrd`` file per demo (``collect --rerun``), per check (``segcheck --rerun``: ``step``
runs on across its demos), per rollout (:class:`~pocr_bench.viz.recorders.RolloutRecorder`) and
per explained failure (``explain --rerun-episodes``, :class:`~pocr_bench.viz.recorders.ReplayRecorder`:
the rollout's entities below ``original/`` and again below each swap's name, ``gt_masks/…``, from
the step the replay branches at, with a ``replays`` log of where each parts from the original),
written headless to a hidden name and renamed into place when complete. Each kind has its own
application id (``pocr-bench-<kind>``, plus ``-<k>-slots`` when it has slots) and its own layout
(:func:`~pocr_bench.viz.layout.views`: only the panels its recordings fill), written beside
them into ``<application id>.rbl`` with each recording (inside every recording it would outweigh
the recording); ``pocr-bench view`` loads them with the recordings, and the viewer applies each
to its own kind.
Nothing here is imported unless a recording is asked for, so the command line stays light.
Timelines: ``step`` (the stored frame or rollout keyframe index) and ``sim_time`` (simulated
seconds).

Entity layout (stable; tests and users rely on it):

=============================  ==================================================================
``camera/rgb``                 the observation, JPEG-compressed
``camera/gt_seg``              ground-truth segmentation; an annotation context names and colours
                               every object (object id ``j`` has palette colour ``j - 1``), the
                               background transparent
``camera/pred_seg``            the bound slots as one label map (slot ``i`` is class ``i + 1``,
                               no slot transparent)
``slots/<i>/mask``             slot ``i``'s mask, a translucent PNG overlay in the slot's palette
                               colour (cleared while the slot is empty)
``slots/<i>/bbox``             slot ``i``'s box, class ``i + 1``: every slot keeps one colour and
                               id across frames. Its label: ``slot 1: distractor_cup`` when the
                               slot holds its reference object, ``slot 1: reference
                               distractor_cup, now banana ✗`` (in red) when it holds another
``slots/<i>/input``            the slot's encoder input (the frame masked to the slot), cropped to
                               the slot and magnified to 48², JPEG; ``/outline`` the mask's
                               outline, ``/label`` the tile's frame with the slot's label
``binding/cost``               the matched (slot x candidate) cost matrix; NaN for slots with no
                               reference
``binding/cost_map``           the same matrix as an image (one pixel a cell, low cost bright; the
                               first column is each slot's colour)
``binding/assignment``         the chosen cell of every bound slot, boxed and labelled with its
                               cost (red for a wrongly bound slot)
``binding/errors``             red boxes on objects that are missed or in the wrong slot
``where/proposals``            every proposed mask, a PNG overlay (proposal ``j`` in palette colour
                               ``j``, so the next two show the same masks in the same colours)
``where/screened_out``         proposals dropped by background screening
``where/suppressed``           proposals dropped by NMS (overlap or too small)
``where/background``           the pixels screening called background
``robot/ee``                   the end-effector position; ``robot/ee/path`` its 3D path
``robot/keyframes``            end-effector positions at the demo's keyframes
``objects/<name>``             each object's pose (a transform with axes)
``policy/action``              the action taken: next keyframe position (a point and an arrow from
                               the end effector; the label says the gripper state)
``policy/expert_action``       the expert's action for the same state, where one exists
``metrics/<name>``             scalars: ``fg_ari``, ``binding_accuracy``, ``binding_errors``,
                               ``gripper_open``, ``action_error_m``, ``success``
``events``                     text: keyframes reached, wrong bindings, the outcome
``attribution/first_error``    a failed rollout's class, logged at the step it first went wrong
=============================  ==================================================================
"""
