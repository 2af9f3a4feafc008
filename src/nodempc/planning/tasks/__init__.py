"""Tasks: other goals for the same trained models, each a cost, a success test, a start distribution and an episode length.

A model of the dynamics serves any goal written as a cost over its predictions; a model-free policy is
trained for one reward. A ``Task`` is what the planner and the plant need to pursue one goal:

=============  ===========================================  ================================  =============================
task           success                                      start                             episode
=============  ===========================================  ================================  =============================
swing_up       the tip above the line (Gymnasium's end)     mpc.start                         ends at the line, mpc.max_steps
tip_height     the tip above ``height``                     Gymnasium's reset                 ends at the height
reach          both joint angles within ``tolerance``       Gymnasium's reset                 ends there
stay_up        time up >= ``success_fraction``              Gymnasium's reset                 fixed ``max_steps``, no end
low_effort     the line, as swing_up (and its effort)       mpc.start, as swing_up            ends at the line
rest           energy within ``tolerance`` of rest          uniform, energy in a range        ends at rest
=============  ===========================================  ================================  =============================

Every episode runs on Gymnasium's Acrobot-v1 (``planning.episodes.run_episodes``). A task whose goal lies beyond the
line or must not stop there runs the same environment through it (``line_ends=False``): Acrobot-v1's
step is a function of the state, and stepping on after ``terminated`` keeps its equations
(tests/test_tasks.py checks it against ``acrobot.step``). The costs, like the swing-up costs, count one
unit of time per 0.2 s step and treat the goal as absorbing (a plan pays nothing once it is met),
except stay_up's, which pays for every step below the line over the whole horizon.

Each task is one class in a module of this package (``base.Task``: its params, cost, success test, figures of
merit and report wording), registered in ``TASKS`` in the order of the table above.
"""

from nodempc.planning.tasks import swing_up, tip_height, reach, stay_up, low_effort, rest  # noqa: F401, I001  (registration order)
from nodempc.planning.tasks.base import TASKS, Task, build, effort, fraction_up, register, task_class
from nodempc.planning.tasks.reach import angle_distance, potential_at
from nodempc.planning.tasks.rest import REST_ENERGY, energetic_start
from nodempc.planning.tasks.summary import summarize

__all__ = [
    "REST_ENERGY", "TASKS", "Task", "angle_distance", "build", "effort", "energetic_start", "fraction_up", "potential_at", "register", "summarize",
    "task_class",
]
