"""The paper's plant as a Python component (docs/components.md): the model's integrator through
``skidsim.plant.integrate`` (the RK4 of the plant service, docs/model.md §6), with a perfect
sensor, the default of ``skidsim.Plant.measure``.

    skidsim run scenarios/paper.toml --plant clients/python/examples/paper_plant.py:PaperPlant

On a scenario without sensor noise and faults it gives the plant service's run bit for bit
(same digest); a scenario with them is refused at their step (``skidsim.Plant.event``).
"""

from __future__ import annotations

import skidsim
from skidsim.plant import integrate


class PaperPlant(skidsim.Plant):
    def step(self, k, u, state, env):
        return integrate(state, u, env, self.scenario.dt, self.scenario.substeps)
