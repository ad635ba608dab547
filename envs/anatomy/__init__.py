"""Patient anatomy: the vessel graph, its generator, the ten shipped patients and file loaders."""

from envs.anatomy.loaders import load_vasculature
from envs.anatomy.patients import list_patients, load_patient
from envs.anatomy.vasculature import Vasculature, VasculatureError, Vessel

__all__ = ["Vasculature", "VasculatureError", "Vessel", "list_patients", "load_patient", "load_vasculature"]
