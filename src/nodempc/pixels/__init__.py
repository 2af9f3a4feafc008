"""Control from pixels: Acrobot-v1's own frames, a conv autoencoder, latent sequence models and MPC in the latent space."""
