"""agrihil.fusion"""
