"""pursuit: learned, marker-free eye-hand tracking by predictive multisensory integration.

Reference implementation of Wijesinghe, Triesch & Shi (2018), Front. Neurorobot. 12:66, on a simulated iCub.
Data flow (one package per stage): world -> senses -> encoder -> control -> learn -> experiments -> reports; the
layers contract in pyproject.toml ([tool.importlinter]) keeps every import pointing down it.
"""

__version__ = "0.1.0"
