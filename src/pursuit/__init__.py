"""pursuit: learned, marker-free eye-hand tracking by predictive multisensory integration.

Reference implementation of Wijesinghe, Triesch & Shi (2018), Front. Neurorobot. 12:66, on a simulated iCub.
Data flow (one package per stage): world -> senses -> env -> encoder -> control -> learn -> experiments -> reports.
"""

__version__ = "0.1.0"
