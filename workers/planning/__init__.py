"""Grasp planning from a depth image (stage 8): the antipodal image sampler, candidate grasp images, the greedy
and cross-entropy policies over a grasp-quality function, and the map from image grasps to 3-D grasps."""
