"""defonet.models: generator, critic, losses, the IcGAN LightningModule, checkpoints.

Import the submodules directly (`defonet.models.checkpoint`, `defonet.models.icgan`); this
package file stays light so loading a checkpoint does not import Lightning.
"""

__all__ = ["checkpoint", "critic", "generator", "icgan", "losses"]
