"""Entry point for LeRobot's plugin discovery (distributions named ``lerobot_policy_*``).

Importing it registers the Gymnasium tasks and the LeRobot env and policy types ``fire``. The
import package ``lerobot_fire`` itself stays light: it registers the Gymnasium ids only,
so ``gym.make`` in a vector-env worker does not pay for importing LeRobot.
"""

import lerobot_fire  # noqa: F401  (Gymnasium ids)
import lerobot_fire.envs.configs  # noqa: F401  (LeRobot env type "fire")
import lerobot_fire.policies.fire.configuration_fire  # noqa: F401  (LeRobot policy type "fire")
