"""maze"""
