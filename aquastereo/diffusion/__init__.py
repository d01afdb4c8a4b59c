"""Diffusion refinement: SD 1.5 + ControlNet-depth under shared noise, with the LR-consistency module.

- :mod:`.weights`: the components, from local folders or single files (nothing is downloaded);
- :mod:`.noise`: one latent noise field per pair, the right view's warped from the left's;
- :mod:`.control`: ControlNet-depth control images from disparity;
- :mod:`.attention`: cross-view self-attention (the right view attends to the left);
- :mod:`.consistency`: the paper's LR-consistency module (soft masks on the ControlNet residuals);
- :mod:`.refiner`: the DDIM loop that puts them together (hybrid img2img, or the paper's text + depth);
- :mod:`.tiny`: tiny random models for tests and dry runs (``python -m aquastereo.diffusion.tiny DIR``).
"""
