"""nodempc: learned-dynamics model predictive control on Gymnasium's Acrobot-v1."""
