"""revertive.task"""
