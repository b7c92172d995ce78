"""agrihil.logging"""
