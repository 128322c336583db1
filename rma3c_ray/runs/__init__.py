"""One training run: its directory, settings, training loop and MLflow tracking (``rma3c-ray train``).

Inside the layer, one way: ``command`` > ``train`` > ``resume`` | ``loop`` > ``metrics`` | ``resolve`` >
``settings`` | ``rundir`` | ``ray_utils`` > ``tracking``."""
